"""The scripts check their output folders before any work (issue #26, scripts/outputs.sh): a
file where a folder belongs, or a folder under a file, is one line and exit 2; nothing runs
(RUN=false would fail any command the script got to)."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def run(script: str, *args: str, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        ["bash", str(SCRIPTS / script), *args],
        env={**os.environ, "RUN": "false", **env},
        capture_output=True,
        text=True,
        timeout=60,
    )


@pytest.fixture
def blocker(tmp_path: Path) -> Path:
    f = tmp_path / "afile"
    f.write_text("keep me")
    return f


@pytest.fixture
def bc(tmp_path: Path) -> Path:
    d = tmp_path / "bc"
    d.mkdir()
    (d / "config.json").write_text(json.dumps({"type": "teleop_lstm"}))
    return d


def one_line(r: subprocess.CompletedProcess) -> str:
    assert r.returncode == 2, r.stderr
    assert r.stdout == "" and len(r.stderr.splitlines()) == 1, r.stderr
    return r.stderr.strip()


def test_make_demos(blocker: Path, tmp_path: Path) -> None:
    rec = str(tmp_path / "rec")
    assert one_line(run("make-demos", "-n", "1", "-o", str(blocker))) == (
        f"make-demos: -o: {blocker} is a file, not a folder; choose another -o"
    )
    assert one_line(run("make-demos", "-n", "1", "-o", rec, "-r", f"{blocker}/ds")) == (
        f"make-demos: -r {blocker}/ds cannot be written: {blocker} is a file, not a folder; "
        "choose another -r"
    )
    assert one_line(run("make-demos", "-n", "1", "-o", rec, "-r", str(blocker))) == (
        f"make-demos: -r: {blocker} is a file, not a folder; choose another -r"
    )
    assert blocker.read_text() == "keep me"


def test_ppo_scripts(blocker: Path, bc: Path) -> None:
    assert one_line(run("ppo-experiment", str(bc), OUT=str(blocker))) == (
        f"ppo-experiment: OUT: {blocker} is a file, not a folder; choose another OUT"
    )
    assert one_line(run("ppo-ablations", str(bc), OUT=f"{blocker}/x", VARIANTS="recipe")) == (
        f"ppo-ablations: OUT: {blocker}/x cannot be made (a file in its path, or no "
        "permission); choose another OUT"
    )


def test_bc_pipeline_checks_its_settings_and_output(blocker: Path, tmp_path: Path) -> None:
    """bc-pipeline refuses a bad budget, expert, force list or OUT before any stage runs."""
    out = str(tmp_path / "out")
    assert one_line(run("bc-pipeline", "huge", OUT=out)) == (
        "bc-pipeline: budget must be 'small', 'full' or 'student', got 'huge'"
    )
    assert one_line(run("bc-pipeline", "student", OUT=out, EXPERT="mpc")) == (
        "bc-pipeline: EXPERT must be ik, ik_gravity, ik_dob or policy:PATH, got 'mpc'"
    )
    assert one_line(run("bc-pipeline", "student", OUT=out, DAGGER_FORCES="10 lots")) == (
        "bc-pipeline: DEMO_FORCES and DAGGER_FORCES list forces ≥ 0 in N, got 'lots'"
    )
    assert one_line(run("bc-pipeline", "student", OUT=str(blocker))) == (
        f"bc-pipeline: OUT: {blocker} is a file, not a folder; choose another OUT"
    )
    assert blocker.read_text() == "keep me"


def test_learned_pipeline_checks_its_settings_and_output(
    blocker: Path, bc: Path, tmp_path: Path
) -> None:
    out = str(tmp_path / "out")
    assert one_line(run("learned-pipeline", OUT=str(blocker))) == (
        f"learned-pipeline: OUT: {blocker} is a file, not a folder; choose another OUT"
    )
    assert one_line(run("learned-pipeline", OUT=out, STEPS="many")) == (
        "learned-pipeline: STEPS must be an integer ≥ 1, got 'many'"
    )
    assert one_line(run("learned-pipeline", OUT=out, STUDENT=str(tmp_path / "none"))) == (
        f"learned-pipeline: STUDENT={tmp_path / 'none'} is not a pretrained_model folder "
        "(no config.json)"
    )
    assert not Path(out).exists()  # refused before anything was made
    assert blocker.read_text() == "keep me"
