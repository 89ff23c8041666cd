"""Force-rich demonstrations: ``record-session --force F1 F2 …`` cycles the episodes through the
levels with the force profile ``evaluate --force`` draws for each level and seed, an ``ik_dob``
expert is told the applied torque (its labels are its own command, not ``ik_gravity``'s), and
the converter's ``observation.effort`` is the previous tick's mean motor torque."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from conversions.frames import ResampleConfig, build_pieces
from conversions.recording import read_episode
from recorders.cli import record_main
from recorders.reading import iter_messages
from recorders.replay import replay_expert_labels
from recorders.session import SessionConfig
from teleop_data import schemas
from teleop_data.contract import OBS_EFFORT


@pytest.fixture(scope="module")
def levels(tmp_path_factory) -> Path:
    """Two door episodes (seeds 7, 8) at 0 and 30 N, driven and labelled by ik_dob."""
    out = tmp_path_factory.mktemp("levels") / "rec"
    argv = ["--task", "door", "--episodes", "2", "--seed", "7", "--force", "0", "30"]
    argv += ["--controller", "ik_dob", "--expert", "ik_dob", "--out", str(out)]
    assert record_main([*argv, "--status-interval", "30"]) == 0
    return out


def _files(folder: Path) -> list[Path]:
    return sorted(folder.glob("episode_*.mcap"))


def test_episodes_cycle_through_the_force_levels(levels) -> None:
    manifest = json.loads((levels / "manifest.json").read_text())
    assert [(e["seed"], e["force_n"]) for e in manifest["episodes"]] == [(7, 0.0), (8, 30.0)]
    infos = [read_episode(f, controller=False, logs=False).info for f in _files(levels)]
    assert [i.force_n for i in infos] == [0.0, 30.0]


def _evaluate_forces(seed: int, force_n: float, ticks: int) -> np.ndarray:
    """The palm forces (ticks, 2, 3) N of evaluate's cell loop for ``seed`` at ``force_n``."""
    from teleop_data.evaluation import _cell_loop

    loop = _cell_loop("ik_dob", "door", force_n, None)
    loop.reset(seed)
    out = []
    for _ in range(ticks):
        loop.tick()
        out.append(loop.sim.wrench().reshape(2, 6)[:, :3])
    return np.array(out)


def test_the_force_profile_is_evaluates_draw(levels) -> None:
    quiet, pushed = (read_episode(f, controller=False, logs=False) for f in _files(levels))
    assert np.abs(quiet.wrench.wrench).max() == 0.0
    recorded = pushed.wrench.wrench.reshape(-1, 2, 6)[:, :, :3]
    assert np.linalg.norm(recorded, axis=-1).max() > 20.0  # the 30 N level, clipped per axis
    expected = _evaluate_forces(8, 30.0, len(recorded))
    np.testing.assert_array_equal(recorded, expected)


def test_an_ik_dob_expert_observes_the_torque(levels) -> None:
    """The labels equal what ik_dob drove (the raw command) and a re-simulated ik_dob's; an
    expert whose observer never heard the torque would label ik_gravity's τ_ff instead."""
    f = _files(levels)[1]
    ticks = read_episode(f, controller=False, logs=False).ticks
    raw = [m.message for m in iter_messages(f, topics=[schemas.TOPIC_COMMAND])]
    np.testing.assert_array_equal([list(c.tau_ff) for c in raw], ticks.expert_tau_ff)
    _, tau, _ = replay_expert_labels(f, "ik_dob")
    np.testing.assert_allclose(ticks.expert_tau_ff, tau, rtol=0, atol=1e-9)
    _, tau_gravity, _ = replay_expert_labels(f, "ik_gravity")
    assert np.abs(ticks.expert_tau_ff - tau_gravity).max() > 1.0  # N·m: the observer acts


def test_observation_effort_is_the_previous_ticks_torque(levels) -> None:
    rec = read_episode(_files(levels)[1], controller=False, logs=False)
    effort = build_pieces(rec, ResampleConfig(), action_source="expert").pieces[0].frames
    effort = effort[OBS_EFFORT]
    assert effort.shape == (len(rec.ticks), 14)
    np.testing.assert_array_equal(effort[0], np.zeros(14, np.float32))
    np.testing.assert_array_equal(effort[1:], rec.ticks.tau[:-1].astype(np.float32))


def test_force_levels_are_checked() -> None:
    assert SessionConfig(force_n=(0, 20.0)).episode_force(3) == 20.0
    assert SessionConfig(force_n=(15,)).force_n == 15.0
    with pytest.raises(ValueError, match="at least one force level"):
        SessionConfig(force_n=())
    with pytest.raises(
        ValueError, match=r"SessionConfig.force_n must be a finite force ≥ 0 N, got -1"
    ):
        SessionConfig(force_n=(0.0, -1))


def test_observation_disturbance_is_ik_dobs_estimate(levels) -> None:
    """On an ik_dob-driven episode the converter's observer is ik_dob's own: τ_ff = g(q) −
    0.8 τ̂ wherever the torque limits did not clip it."""
    from teleop_data.contract import OBS_DISTURBANCE
    from teleop_data.dob import ArmDynamics, DOBConfig
    from teleop_data.robot import TORQUE_LIMITS

    rec = read_episode(_files(levels)[1], controller=False, logs=False)
    frames = build_pieces(rec, ResampleConfig(), action_source="expert").pieces[0].frames
    est = frames[OBS_DISTURBANCE].astype(np.float64)
    assert np.abs(est).max() > 1.0  # N·m: the 30 N push is seen
    dyn = ArmDynamics()
    g = np.array([dyn.gravity(s[:14]) for s in rec.ticks.state])
    want = g - DOBConfig().gain * est
    free = np.abs(want) < TORQUE_LIMITS - 1e-3
    label = rec.ticks.expert_tau_ff  # ik_dob's raw command (the executed one starts held)
    np.testing.assert_allclose(label[free], want[free], rtol=0, atol=1e-4)


def test_observation_ik_is_the_ik_solution_ik_dob_commanded(levels) -> None:
    """The converter's IK replay over the recorded ticks gives ik_dob's own joint targets (its
    IK, told the same executed commands): the label an IK-residual student adds nothing to."""
    from teleop_data.contract import OBS_IK

    for f in _files(levels):
        rec = read_episode(f, controller=False, logs=False)
        frames = build_pieces(rec, ResampleConfig(), action_source="expert").pieces[0].frames
        np.testing.assert_array_equal(frames[OBS_IK], rec.ticks.expert_q_command.astype(np.float32))
