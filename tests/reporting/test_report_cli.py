"""Tests for the ``report`` command and the reporting stage (figures, paired episodes)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from report_helpers import result as _result

from reporting.cli import main

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture
def results_dir(tmp_path: Path) -> Path:
    d = tmp_path / "compare"
    d.mkdir()
    for label, off in (("ik", 0.0), ("ik_gravity", -0.2), ("ik_dob", -0.5)):
        (d / f"{label}.json").write_text(json.dumps(_result(label, label, off, (0.0, 20.0, 40.0))))
    return d


def test_tables_out_twice_same_bytes(results_dir: Path, tmp_path: Path) -> None:
    a, b = tmp_path / "a.md", tmp_path / "b.md"
    assert main(["tables", str(results_dir), "--out", str(a)]) == 0
    assert main(["tables", *sorted(map(str, results_dir.iterdir())), "--out", str(b)]) == 0
    assert a.read_bytes() == b.read_bytes()
    assert "| ik_dob | 20/40 N | 16 |" in a.read_text()


def test_tables_insert_keeps_the_prose(results_dir: Path, tmp_path: Path) -> None:
    doc = tmp_path / "results.md"
    head = "# Results\n\nProse by hand.\n\n<!-- report:begin comparison -->\n"
    tail = "<!-- report:end comparison -->\n\nMore prose.\n"
    doc.write_text(head + "stale\n" + tail)
    assert main(["tables", str(results_dir), "--insert", str(doc)]) == 0
    text = doc.read_text()
    assert text.startswith(head) and text.endswith(tail) and "stale" not in text
    once = doc.read_bytes()
    assert main(["tables", str(results_dir), "--insert", str(doc)]) == 0
    assert doc.read_bytes() == once


def test_tables_errors(results_dir: Path, tmp_path: Path, capsys) -> None:
    assert main(["tables", str(tmp_path / "nothing")]) == 1
    assert "no such file or folder" in capsys.readouterr().err
    assert main(["tables", str(results_dir), "--controllers", "mpc"]) == 1
    assert "present: ik, ik_gravity, ik_dob" in capsys.readouterr().err


def test_figures_written(results_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "docs"
    assert main(["figures", str(results_dir), "--outdir", str(out), "--prefix", "t"]) == 0
    for name in ("t_success_vs_force.png", "t_tracking_vs_force.png"):
        data = (out / name).read_bytes()
        assert data.startswith(PNG) and len(data) > 10_000


def test_sweep_series_numbers(results_dir: Path) -> None:
    from reporting.figures import sweep_series
    from reporting.tables import load_cells

    f, m, lo, hi = sweep_series(load_cells([results_dir]), "ik_dob", "door", "tracking_error_cm")
    np.testing.assert_array_equal(f, [0.0, 20.0, 40.0])
    np.testing.assert_allclose(m, [1.15 - 0.5, 3.15 - 0.5, 5.15 - 0.5], atol=1e-12)
    assert (lo < m).all() and (m < hi).all()


def test_learning_curve(tmp_path: Path, capsys) -> None:
    log = tmp_path / "ppo.jsonl"
    rows = [{"step": 1000 * i, "success": i / 10, "tracking_cm": 5 - i / 3} for i in range(10)]
    log.write_text("\n".join(json.dumps(r) for r in rows) + "\n\n")
    out = tmp_path / "curve.png"
    assert main(["curve", str(log), "--out", str(out)]) == 0
    assert out.read_bytes().startswith(PNG)
    assert main(["curve", str(log), "--out", str(out), "--y", "reward"]) == 1
    assert (
        "no row has 'reward'; keys present: step, success, tracking_cm" in capsys.readouterr().err
    )
    log.write_text(log.read_text() + '{"step": 10000, "succ')  # cut by a kill: skipped
    assert main(["curve", str(log), "--out", str(out)]) == 0
    log.write_text('{"step": 1}\n[1, 2]\n')
    assert main(["curve", str(log), "--out", str(out)]) == 1
    assert "ppo.jsonl:2: expected a JSON object" in capsys.readouterr().err


def test_paired_episode_reproduces_the_evaluation(tmp_path: Path) -> None:
    from reporting.episode import save_side_by_side, trace_episode, tracking_figure
    from teleop_data.evaluation import run_cell

    eps = [trace_episode(c, "door", 2, 20.0) for c in ("ik", "dob=ik_dob")]
    assert [e.label for e in eps] == ["ik", "dob"]
    # The traced episode (visual model) is the evaluation's episode (training model) exactly.
    cell = run_cell("ik_dob", "door", 20.0, 1, 2)["per_episode"][0]
    assert eps[1].view.n * 0.02 == pytest.approx(cell["duration_s"])
    assert np.nanmean(eps[1].tracking_cm()) == pytest.approx(cell["tracking_error_cm"], rel=1e-9)
    assert eps[1].success == bool(cell["success"])
    # Same seed: the same force on both robots, tick by tick.
    n = min(e.view.n for e in eps)
    np.testing.assert_array_equal(eps[0].view.force[:n], eps[1].view.force[:n])
    png = tracking_figure(eps, tmp_path / "ts.png")
    assert png.read_bytes().startswith(PNG)
    rrd = save_side_by_side(eps, tmp_path / "paired.rrd", meshes=False)
    rows = _rrd_rows(rrd)
    for ep, root in zip(eps, ("ik", "dob"), strict=True):
        assert rows[f"/world/{root}/bodies/right_gripper"]["temporal"] == ep.view.n
        assert rows[f"/plots/{root}/tracking/left"]["temporal"] == ep.view.n
    assert rows["/world/dob"]["static"] >= 1  # the side-by-side offset


def _rrd_rows(path: Path) -> dict[str, dict[str, int]]:
    """Rows per entity path of a saved recording, static and temporal."""
    from collections import defaultdict

    out: dict[str, dict[str, int]] = defaultdict(lambda: {"static": 0, "temporal": 0})
    from rerun.experimental import RrdReader

    for c in RrdReader(str(path)).store().stream():
        out[str(c.entity_path)]["static" if c.is_static else "temporal"] += c.num_rows
    return dict(out)


def test_episode_cli_refuses_bad_input(capsys) -> None:
    assert (
        main(["episode", "--task", "door", "--seed", "1", "--png", "x.png", "--operator", "a=1"])
        == 2
    )
    assert "unknown key 'a'" in capsys.readouterr().err
    assert main(["episode", "--task", "door", "--seed", "1"]) == 2
    assert "nothing to write" in capsys.readouterr().err
    assert main(["episode", "--task", "door", "--seed", "1", "--save", "x.mcap"]) == 2
    assert "--save must end in .rrd" in capsys.readouterr().err
