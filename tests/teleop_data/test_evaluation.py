"""Tests for the closed-loop evaluation (teleop_data.evaluation) and the ``evaluate`` CLI.

Episodes are short (pick_place ~1 s, door ~0.5 s of wall time each), so every test runs a
handful at most.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from teleop_data.contract import TASKS
from teleop_data.controllers import CONTROLLERS
from teleop_data.evaluation import (
    CELL_METRICS,
    EvalConfig,
    format_table,
    nan_to_none,
    run_cell,
)

REPO_ROOT = Path(__file__).resolve().parents[2]
SEED = 7
CELL_KEYS = {
    "controller",
    "label",
    "task",
    "force_n",
    "force_cap_n",
    "episodes",
    "seeds",
    *CELL_METRICS,
    "per_episode",
    "wall_s",
}


@pytest.fixture(scope="module")
def cell() -> dict:
    return run_cell("ik", "pick_place", 0.0, 2, SEED)


def run_cli(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "teleop_data.cli.evaluate", *args],
        cwd=REPO_ROOT,
        env={**os.environ, **(env or {})},
        capture_output=True,
        text=True,
        timeout=60,
    )


def assert_one_line_error(proc: subprocess.CompletedProcess, code: int) -> str:
    assert proc.returncode == code, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("evaluate: error: ")
    return lines[0]


# --------------------------------------------------------------------------------------------
# run_cell
# --------------------------------------------------------------------------------------------


def test_run_cell_fields(cell: dict) -> None:
    assert set(cell) == CELL_KEYS
    assert cell["controller"] == "ik"
    assert cell["task"] == "pick_place"
    assert cell["force_n"] == 0.0
    assert cell["episodes"] == 2
    assert cell["seeds"] == [SEED, SEED + 1]
    assert 0.0 <= cell["success_rate"]["mean"] <= 1.0
    lo, hi = cell["success_rate"]["ci95"]
    assert 0.0 <= lo <= cell["success_rate"]["mean"] <= hi <= 1.0
    tr = cell["tracking_error_cm"]
    assert math.isfinite(tr["mean"]) and tr["mean"] >= 0.0
    assert math.isfinite(tr["p95"]) and tr["p95"] >= tr["mean"] * 0.5
    for key in ("orientation_error_deg", "smoothness_rad_s2", "jerk", "torque_nm", "energy"):
        assert {"mean", "ci95", "n"} <= set(cell[key]), key
        assert cell[key]["mean"] is None or cell[key]["mean"] >= 0.0, key
    assert [ep["seed"] for ep in cell["per_episode"]] == cell["seeds"]
    for ep in cell["per_episode"]:
        assert ep["duration_s"] > 0.0
        assert ep["success"] in (0.0, 1.0)
    assert cell["wall_s"] > 0.0
    json.dumps(cell, allow_nan=False)  # JSON-ready: no NaN anywhere


def test_run_cell_is_deterministic(cell: dict) -> None:
    again = run_cell("ik", "pick_place", 0.0, 2, SEED)
    assert again["per_episode"] == cell["per_episode"]


def test_episode_depends_only_on_its_seed(cell: dict) -> None:
    # Episode SEED+1 alone, in a fresh cell, equals the second episode of the fixture's cell:
    # nothing leaks between episodes, so cells split or run in parallel pair up by seed.
    alone = run_cell("ik", "pick_place", 0.0, 1, SEED + 1)
    assert alone["per_episode"] == cell["per_episode"][1:]


def test_run_cell_progress_called_per_episode() -> None:
    calls: list[int] = []
    out = run_cell("ik", "door", 0.0, 2, 0, progress=calls.append)
    assert calls == [1, 1]
    assert out["seeds"] == [0, 1]


def test_format_table(cell: dict) -> None:
    table = format_table({"cells": [cell, {**cell, "force_n": 15.0}]})
    lines = table.splitlines()
    assert len(lines) == 4  # header, separator, two cells
    assert lines[0].startswith("| controller | task | force N | episodes | success %")
    assert "| ik | pick_place | 15 | 2 |" in lines[3]
    assert all(line.count("|") == lines[0].count("|") for line in lines)


def test_format_table_undefined_values(cell: dict) -> None:
    blank = {"mean": None, "ci95": [None, None], "n": 0}
    row = {**cell, **{k: dict(blank) for k in CELL_METRICS}}
    row["tracking_error_cm"] = {**blank, "p95": None}
    assert "| – | – / – | – |" in format_table([row])


# --------------------------------------------------------------------------------------------
# EvalConfig and helpers
# --------------------------------------------------------------------------------------------


def test_eval_config_defaults() -> None:
    c = EvalConfig()
    assert (c.controllers, c.tasks, c.forces_n, c.episodes, c.seed, c.jobs) == (
        ("ik",),
        TASKS,
        (0.0,),
        50,
        0,
        1,
    )
    c = EvalConfig(controllers="policy:some/dir", tasks=["door"], forces_n=[0, 15])
    assert c.controllers == ("policy:some/dir",)
    assert c.tasks == ("door",) and c.forces_n == (0.0, 15.0)
    assert c.n_episodes_total == 100
    c = EvalConfig(controllers=["ik", "BC=policy:a/b@int8"], tasks="door", forces_n=[0, 30])
    assert c.n_episodes_total == 200
    assert c.cells()[:3] == [
        ("ik", "door", 0.0),
        ("ik", "door", 30.0),
        ("BC=policy:a/b@int8", "door", 0.0),
    ]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"episodes": 0}, r"EvalConfig\.episodes .*0"),
        ({"jobs": 0}, r"EvalConfig\.jobs .*0"),
        ({"seed": -1}, r"EvalConfig\.seed .*-1"),
        ({"forces_n": (0.0, -5.0)}, r"EvalConfig\.forces_n: -5\.0 must be ≥ 0"),
        ({"forces_n": (float("nan"),)}, r"EvalConfig\.forces_n: nan is not a finite"),
        ({"forces_n": ()}, r"EvalConfig\.forces_n"),
        ({"tasks": ("door", "dance")}, r"unknown task 'dance'; valid: pick_place, door"),
        ({"tasks": ()}, r"EvalConfig\.tasks"),
        ({"controllers": "mpc"}, r"unknown controller 'mpc'; valid: ik, ik_gravity, ik_dob, poli"),
        ({"controllers": "policy:"}, r"EvalConfig\.controllers: policy controller needs a path"),
        ({"controllers": ()}, r"EvalConfig\.controllers must name"),
        ({"controllers": ("ik", "ik.=ik_dob")}, r"share the label 'ik'"),
        ({"controllers": ("ik=ik_dob",)}, r"would label ik_dob as the controller ik"),
        ({"operator": {"speed": 1.0}}, r"EvalConfig\.operator: unknown operator key 'speed'"),
        ({"operator": {"speed_mps": [0.3, 0.1]}}, r"speed_mps must satisfy 0 ≤ lo ≤ hi"),
    ],
)
def test_eval_config_rejects(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        EvalConfig(**kwargs)


def test_controller_names_match_make_controller() -> None:
    from teleop_data.controllers import CLASSICAL_CONTROLLERS, make_controller
    from teleop_data.evaluation import _CLASSICAL

    assert CONTROLLERS == ("ik", "ik_gravity", "ik_dob", "policy:PATH[@int8]")
    assert _CLASSICAL == CLASSICAL_CONTROLLERS
    with pytest.raises(ValueError, match=r"valid: ik, ik_gravity, ik_dob, policy:PATH\[@int8\]"):
        make_controller("mpc")


def test_nan_to_none() -> None:
    import numpy as np

    nan = float("nan")
    got = nan_to_none({"a": nan, "b": [1.0, (nan, 2)], "c": {"d": np.float64(nan)}, "e": "x"})
    assert got == {"a": None, "b": [1.0, [None, 2]], "c": {"d": None}, "e": "x"}
    assert nan_to_none(np.array([1.0, nan])) == [1.0, None]
    assert type(nan_to_none(np.int64(3))) is int


# --------------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------------


def test_cli_unknown_task() -> None:
    line = assert_one_line_error(run_cli("--task", "juggle"), 2)
    assert line == (
        "evaluate: error: unknown task 'juggle'; valid: pick_place, door, bimanual_insert, all"
    )


def test_cli_unknown_controller() -> None:
    line = assert_one_line_error(run_cli("--controller", "mpc", "--task", "door"), 2)
    assert (
        line == "evaluate: error: unknown controller 'mpc'; valid: ik, ik_gravity, ik_dob, "
        "policy:PATH[@int8]"
    )


@pytest.mark.parametrize("args", [("--episodes", "-3"), ("--force", "0", "heavy")])
def test_cli_bad_numbers(args: tuple[str, ...]) -> None:
    proc = run_cli(*args)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines()[-1].startswith("evaluate: error: argument ")


def test_cli_missing_robot_model(tmp_path: Path) -> None:
    root = tmp_path / "menagerie"
    root.mkdir()
    cache = tmp_path / "cache"  # where mujoco_menagerie would otherwise download to
    cache.mkdir()
    proc = run_cli(
        "--task",
        "door",
        "--episodes",
        "1",
        env={"MENAGERIE_ROOT": str(root), "MENAGERIE_CACHE_DIR": str(cache)},
    )
    line = assert_one_line_error(proc, 1)
    assert "MENAGERIE_ROOT" in line


def test_cli_policy_not_implemented() -> None:
    line = assert_one_line_error(run_cli("--controller", "policy:nowhere", "--task", "door"), 1)
    assert "policy" in line


def test_cli_writes_json(tmp_path: Path) -> None:
    out = tmp_path / "nested" / "results.json"
    md = tmp_path / "table.md"
    proc = run_cli(
        "--task", "door", "--episodes", "1", "--force", "0", "15",
        "--out", str(out), "--markdown", str(md), "--no-progress",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    result = json.loads(out.read_text())
    assert set(result) == {"config", "operator", "machine", "created", "wall_s", "cells"}
    assert result["config"]["operator"] == {}
    assert result["operator"]["speed_mps"] == [0.16, 0.24]
    assert result["config"]["tasks"] == ["door"]
    assert result["config"]["forces_n"] == [0.0, 15.0]
    assert result["machine"]["python"] and result["machine"]["mujoco"]
    cells = result["cells"]
    assert len(cells) == 2
    assert [(c["task"], c["force_n"]) for c in cells] == [("door", 0.0), ("door", 15.0)]
    for c in cells:
        assert set(c) == CELL_KEYS
        assert c["controller"] == "ik" and c["episodes"] == 1 and c["seeds"] == [0]
        assert 0.0 <= c["success_rate"]["mean"] <= 1.0
        assert c["tracking_error_cm"]["mean"] >= 0.0
        assert len(c["per_episode"]) == 1
    # Same seed, same layout: both force levels start from the same episode.
    assert cells[0]["per_episode"][0]["seed"] == cells[1]["per_episode"][0]["seed"] == 0
    table = md.read_text()
    assert table.strip() in proc.stdout
    assert "| ik | door | 15 | 1 |" in table


@pytest.mark.slow
def test_evaluate_parallel_matches_serial() -> None:
    from teleop_data.evaluation import evaluate

    config = EvalConfig(tasks=("door",), forces_n=(0.0, 15.0), episodes=1, seed=3)
    serial = evaluate(config, progress=False)
    parallel = evaluate(EvalConfig(**{**vars(config), "jobs": 2}), progress=False)
    assert [c["per_episode"] for c in parallel["cells"]] == [
        c["per_episode"] for c in serial["cells"]
    ]
    assert parallel["config"]["jobs"] == 2


# --------------------------------------------------------------------------------------------
# Several controllers, paired seeds, operator overrides
# --------------------------------------------------------------------------------------------


def _forces_per_tick(controller: str, seed: int) -> tuple[dict, np.ndarray]:
    """The layout and the palm forces of every tick of one 30 N door episode."""
    from teleop_data.controllers import make_controller
    from teleop_data.forces import ForceConfig
    from teleop_data.loop import TeleopLoop
    from teleop_data.operators import make_operator
    from teleop_data.sim import TeleopSim

    loop = TeleopLoop(
        TeleopSim("door", force=ForceConfig(magnitude_n=30.0)),
        make_controller(controller),
        make_operator("door"),
    )
    layout = loop.reset(seed)
    wrenches = [loop.tick().wrench for _ in range(100)]
    return layout, np.array(wrenches)


def test_paired_seeds_same_layout_and_forces_across_controllers() -> None:
    # Pairing: the episode's layout and its force profile depend on the seed only, never on
    # what the controller does, so the controllers face the same disturbance tick by tick.
    layout_a, forces_a = _forces_per_tick("ik", 11)
    layout_b, forces_b = _forces_per_tick("ik_dob", 11)
    assert repr(layout_a) == repr(layout_b)
    np.testing.assert_array_equal(forces_a, forces_b)
    assert np.abs(forces_a).max() > 5.0  # the force is on
    _, forces_c = _forces_per_tick("ik", 12)
    assert not np.array_equal(forces_a, forces_c)


def test_cli_several_controllers_to_a_folder(tmp_path: Path) -> None:
    out = tmp_path / "compare"
    proc = run_cli(
        "--controller", "ik", "dob=ik_dob", "--task", "door", "--episodes", "2", "--seed", "5",
        "--operator", "speed_mps=0.3", "reaction_delay_s=0.1,0.2",
        "--out", str(out), "--no-progress",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in out.iterdir()) == ["dob.json", "ik.json"]
    a = json.loads((out / "ik.json").read_text())
    b = json.loads((out / "dob.json").read_text())
    assert a["config"]["controllers"] == ["ik"] and b["config"]["controllers"] == ["dob=ik_dob"]
    assert [c["label"] for c in b["cells"]] == ["dob"] and b["cells"][0]["controller"] == "ik_dob"
    for r in (a, b):
        assert r["config"]["operator"] == {"speed_mps": [0.3, 0.3], "reaction_delay_s": [0.1, 0.2]}
        assert r["operator"]["speed_mps"] == [0.3, 0.3]
        assert r["operator"]["correction_gain"] == 2.5
        assert r["cells"][0]["seeds"] == [5, 6]
        assert r["wall_s"] == pytest.approx(r["cells"][0]["wall_s"])
        assert r["run_wall_s"] >= r["wall_s"]
        assert [e["seed"] for e in r["cells"][0]["per_episode"]] == [5, 6]
    assert "| dob | door | 0 | 2 |" in proc.stdout


@pytest.mark.parametrize(
    ("item", "match"),
    [
        ("speed=0.3", r"unknown key 'speed'; valid keys: rates_hz \(default 72,80,90\), "),
        ("speed_mps", "expects KEY=VALUE, got 'speed_mps'"),
        ("speed_mps=fast", "speed_mps: 'fast' is not a number"),
        ("speed_mps=0.1,0.2,0.3", "expected LO,HI or one number"),
        ("speed_mps=0.3,0.1", "speed_mps must satisfy 0 ≤ lo ≤ hi"),
        ("correction_gain=-1", "correction_gain must be ≥ 0"),
        ("overshoot_prob=1.5", "overshoot_prob must be in \\[0, 1\\]"),
        ("latency_s=nan", "latency_s: 'nan' is not a finite number"),
        ("rates_hz=0", "rates_hz must be positive"),
    ],
)
def test_operator_overrides_refused(item: str, match: str) -> None:
    from teleop_data.operators.overrides import parse_overrides

    with pytest.raises(ValueError, match=match):
        parse_overrides([item])


def test_operator_overrides_parsed() -> None:
    from teleop_data.operators.overrides import operator_config, parse_overrides

    got = parse_overrides(
        [
            "speed_mps=0.3",
            "latency_s=0.01,0.02",
            "rates_hz=60",
            "correction_gain=0",
            "regrip_prob=0",
        ]
    )
    assert got == {
        "speed_mps": (0.3, 0.3),
        "latency_s": (0.01, 0.02),
        "rates_hz": (60.0,),
        "correction_gain": 0.0,
        "regrip_prob": 0.0,
    }
    cfg = operator_config(got)
    assert cfg.speed_mps == (0.3, 0.3) and cfg.rates_hz == (60.0,) and cfg.correction_gain == 0.0
    assert cfg.tremor_hz == (8.0, 12.0)  # untouched fields keep their defaults


def test_operator_override_changes_the_episode() -> None:
    base = run_cell("ik", "door", 0.0, 1, 3)
    slow = run_cell("ik", "door", 0.0, 1, 3, operator={"speed_mps": [0.05, 0.05]})
    assert slow["per_episode"][0]["duration_s"] > base["per_episode"][0]["duration_s"] + 0.5


def test_cli_bad_operator_refused_with_valid_names() -> None:
    line = assert_one_line_error(run_cli("--operator", "tremor=2", "--task", "door"), 2)
    assert "unknown key 'tremor'" in line
    for key in ("speed_mps", "reaction_delay_s", "tremor_amp_m", "latency_s", "correction_gain"):
        assert key in line
    line = assert_one_line_error(run_cli("--operator", "speed_mps=-1", "--task", "door"), 2)
    assert "speed_mps" in line and "lo ≤ hi" in line


def test_cli_resume_runs_only_the_missing_controllers(tmp_path: Path) -> None:
    out = tmp_path / "compare"
    common = (
        "--task",
        "door",
        "--episodes",
        "1",
        "--seed",
        "4",
        "--no-progress",
        "--out",
        str(out),
    )
    first = run_cli("--controller", "ik", *common)
    assert first.returncode == 0, first.stderr
    saved = (out / "ik.json").read_bytes()
    again = run_cli("--controller", "ik", "ik_gravity", "--resume", *common)
    assert again.returncode == 0, again.stderr
    assert f"kept {out / 'ik.json'}" in again.stderr
    assert f"wrote {out / 'ik_gravity.json'}" in again.stderr
    assert f"wrote {out / 'ik.json'}" not in again.stderr
    assert (out / "ik.json").read_bytes() == saved  # untouched
    assert (
        "| ik | door | 0 | 1 |" in again.stdout and "| ik_gravity | door | 0 | 1 |" in again.stdout
    )
    done = run_cli("--controller", "ik", "ik_gravity", "--resume", *common)
    assert done.returncode == 0 and "nothing to run" in done.stderr
    other = run_cli(
        "--controller", "ik", "--resume", *common[:-3], "--seed", "9", "--out", str(out)
    )
    line = assert_one_line_error(other, 2)
    assert "was made with other seed" in line
    line = assert_one_line_error(run_cli("--resume", "--out", str(tmp_path / "x.json")), 2)
    assert "--resume needs --out FOLDER" in line
