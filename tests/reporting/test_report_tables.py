"""Tests for the comparison report (reporting.tables): pooled statistics, paired differences,
byte-identical regeneration, marker blocks. Synthetic JSON only: no simulation."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from report_helpers import result as _result

from reporting.tables import (
    ReportError,
    build_report,
    insert_block,
    load_cells,
    paired,
    pooled,
    table1,
)
from teleop_data.metrics import mean_ci95, wilson_interval


@pytest.fixture
def results_dir(tmp_path: Path) -> Path:
    d = tmp_path / "compare"
    d.mkdir()
    for label, spec, off in (
        ("ik", "ik", 0.0),
        ("ik_dob", "ik_dob", -0.5),
        ("BC", "policy:x", 0.2),
    ):
        (d / f"{label}.json").write_text(json.dumps(_result(label, spec, off)))
    return d


def test_pooled_and_paired_numbers(results_dir: Path) -> None:
    res = load_cells([results_dir])
    assert res.labels() == ["ik", "ik_dob", "BC"]  # classical first, then the rest sorted
    ik = [c for c in res.cells if c.label == "ik" and c.force_n == 30.0]
    dob = [c for c in res.cells if c.label == "ik_dob" and c.force_n == 30.0]
    values = [1.0 + k * 0.1 + 3.0 for k in range(4)] * 2
    got = pooled(ik, "tracking_error_cm")
    want = mean_ci95(values)
    assert got["mean"] == pytest.approx(want["mean"], abs=1e-12)
    assert got["ci95"] == pytest.approx(want["ci95"], abs=1e-12)
    s = pooled(ik, "success")  # 4 of 8 succeed
    assert s["mean"] == 0.5 and s["ci95"] == pytest.approx(list(wilson_interval(4, 8)))
    d = paired(dob, ik, "tracking_error_cm")
    assert d["n"] == 8 and d["mean"] == pytest.approx(-0.5, abs=1e-12)
    assert d["ci95"] == pytest.approx([-0.5, -0.5], abs=1e-9)  # a constant difference
    ds = paired(dob, ik, "success")  # percentage points: +100 on the 4 odd seeds of 8
    assert ds["mean"] == pytest.approx(50.0)
    assert ds["n"] == 8


def test_report_is_byte_identical_from_the_same_json(results_dir: Path, tmp_path: Path) -> None:
    first = build_report(load_cells([results_dir]))
    copy = tmp_path / "copy"
    copy.mkdir()
    for f in sorted(results_dir.iterdir()):  # same JSON re-serialised: same bytes out
        (copy / f.name).write_text(json.dumps(json.loads(f.read_text()), indent=2))
    second = build_report(load_cells([copy]))
    assert first.encode() == second.encode()
    assert first.endswith("\n") and "\r" not in first
    assert "| ik_dob | 0 N | 8 | −0.50 [−0.50, −0.50] |" in first
    assert "### `pick_place`" in first and "### `door`" in first
    assert str(tmp_path) not in first  # no machine paths, only file names


def test_table1_layout(results_dir: Path) -> None:
    lines = table1(load_cells([results_dir])).splitlines()
    assert lines[0] == (
        "| controller | tracking cm · 0 N | smoothness rad/s² · 0 N | success % · 0 N | "
        "torque N·m · 0 N | tracking cm · 30 N | smoothness rad/s² · 30 N | success % · 30 N | "
        "torque N·m · 30 N |"
    )
    assert [line.split(" | ")[0] for line in lines[2:]] == ["| ik", "| ik_dob", "| BC"]
    ik = lines[2].split(" | ")
    assert ik[3] == "100 (68–100)"  # 8 of 8 at 0 N, Wilson interval
    assert ik[7] == "50 (22–78)"  # 4 of 8 at 30 N


def test_cells_found_twice_are_refused(results_dir: Path) -> None:
    with pytest.raises(ReportError, match="ik / pick_place / 0 N is also in ik.json"):
        load_cells([results_dir, results_dir / "ik.json"])


def test_unpaired_seeds_are_flagged(results_dir: Path) -> None:
    r = json.loads((results_dir / "BC.json").read_text())
    r["cells"][0]["seeds"] = [5, 6, 7, 8]
    (results_dir / "BC.json").write_text(json.dumps(r))
    assert "**unpaired**: pick_place at 0 N" in build_report(load_cells([results_dir]))


def test_not_a_result_is_refused(tmp_path: Path) -> None:
    bad = tmp_path / "x.json"
    bad.write_text('{"hello": 1}')
    with pytest.raises(ReportError, match="not an `evaluate --out` result"):
        load_cells([bad])
    with pytest.raises(ReportError, match="no such file"):
        load_cells([tmp_path / "missing.json"])


PROSE = (
    "# Results\n\nSome prose the lead wrote, with trailing spaces   \n"
    + """and a table that is not ours:

| a | b |
| --- | --- |

<!-- report:begin comparison -->
old generated text
<!-- report:end comparison -->

More prose after the block.
"""
)


def test_insert_block_replaces_only_between_markers() -> None:
    out = insert_block(PROSE, "comparison", "new table\n")
    before, after = PROSE.split("old generated text\n")
    assert out == before + "new table\n" + after
    assert insert_block(out, "comparison", "new table\n") == out  # idempotent


def test_insert_block_appends_when_absent_and_refuses_broken_markers() -> None:
    out = insert_block("# Title\n", "sweep", "body")
    assert out == "# Title\n\n<!-- report:begin sweep -->\nbody\n<!-- report:end sweep -->\n"
    assert insert_block(out, "sweep", "other\n").startswith("# Title\n\n<!-- report:begin sweep")
    twice = PROSE + "<!-- report:begin comparison -->\n"
    with pytest.raises(ReportError, match="expected one"):
        insert_block(twice, "comparison", "x")
    with pytest.raises(ReportError, match="block name"):
        insert_block(PROSE, "bad name", "x")


def test_undefined_values_render_as_dash(results_dir: Path) -> None:
    r = json.loads((results_dir / "ik.json").read_text())
    for c in r["cells"]:
        for ep in c["per_episode"]:
            ep["tracking_error_cm"] = None  # never engaged: NaN saved as null
    (results_dir / "ik.json").write_text(json.dumps(r))
    res = load_cells([results_dir])
    ik = [c for c in res.cells if c.label == "ik"]
    assert math.isnan(pooled(ik, "tracking_error_cm")["mean"])
    line = table1(res).splitlines()[2]
    assert line.startswith("| ik | – |")
    assert np.isfinite(pooled(ik, "torque_nm")["mean"])
