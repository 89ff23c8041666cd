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
    "task",
    "force_n",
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
    assert (c.controller, c.tasks, c.forces_n, c.episodes, c.seed, c.jobs) == (
        "ik",
        TASKS,
        (0.0,),
        50,
        0,
        1,
    )
    c = EvalConfig(controller="policy:some/dir", tasks=["door"], forces_n=[0, 15])
    assert c.tasks == ("door",) and c.forces_n == (0.0, 15.0)
    assert c.n_episodes_total == 100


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
        ({"controller": "mpc"}, r"unknown controller 'mpc'; valid: ik, ik_gravity, policy:PATH"),
        ({"controller": "policy:"}, r"EvalConfig\.controller: policy controller needs a path"),
    ],
)
def test_eval_config_rejects(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        EvalConfig(**kwargs)


def test_controller_names_match_make_controller() -> None:
    from teleop_data.controllers import make_controller

    assert CONTROLLERS == ("ik", "ik_gravity", "policy:PATH[@int8]")
    with pytest.raises(ValueError, match=r"valid: ik, ik_gravity, policy:PATH\[@int8\]"):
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
        line
        == "evaluate: error: unknown controller 'mpc'; valid: ik, ik_gravity, policy:PATH[@int8]"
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
    assert set(result) == {"config", "machine", "created", "cells"}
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
