"""DAgger support in the loop: the expert's label every tick, who drives (β per episode), and
the expert told the executed command."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from teleop_data.controllers import make_controller
from teleop_data.loop import TeleopLoop
from teleop_data.operators import make_operator
from teleop_data.sim import TeleopSim

logging.getLogger("teleop_data.safety").setLevel(logging.ERROR)
TICKS = 60


class Spy:
    """Wraps a controller and keeps what it was asked and told."""

    def __init__(self, inner) -> None:
        self.inner, self.name = inner, inner.name
        self.acted: list[np.ndarray] = []
        self.synced: list[np.ndarray] = []

    def reset(self, q):
        self.acted.clear()
        self.synced.clear()
        self.inner.reset(q)

    def act(self, obs, active):
        q, tau = self.inner.act(obs, active)
        self.acted.append(np.array(q))
        return q, tau

    def sync(self, q):
        self.synced.append(np.array(q))
        self.inner.sync(q)


@pytest.fixture(scope="module")
def sim() -> TeleopSim:
    return TeleopSim("pick_place")


def _run(sim, seed: int, expert=None, beta: float = 0.0, controller=None):
    ctrl = controller or make_controller("ik")
    loop = TeleopLoop(sim, ctrl, make_operator("pick_place"), expert=expert, beta=beta)
    loop.reset(seed)
    return loop, [loop.tick() for _ in range(TICKS)]


def test_an_expert_that_does_not_drive_changes_nothing_else(sim) -> None:
    _, plain = _run(sim, 3)
    loop, labelled = _run(sim, 3, expert=make_controller("ik_gravity"), beta=0.0)
    assert not loop.expert_drives
    for a, b in zip(plain, labelled, strict=True):
        np.testing.assert_array_equal(a.q, b.q)
        np.testing.assert_array_equal(a.q_command, b.q_command)
        assert a.expert_q_command is None and b.expert_q_command.shape == (14,)
        assert b.expert_tau_ff.shape == (14,)
    # ik_gravity's τ_ff is the gravity torque of the measured joints; ik's is 0.
    assert np.abs(np.stack([r.expert_tau_ff for r in labelled])).max() > 1.0
    assert np.abs(np.stack([r.tau_ff for r in labelled])).max() == 0.0


def test_the_driving_expert_is_executed_and_both_are_told_the_command(sim) -> None:
    expert, ctrl = Spy(make_controller("ik_gravity")), Spy(make_controller("ik"))
    loop, recs = _run(sim, 4, expert=expert, beta=1.0, controller=ctrl)
    assert loop.expert_drives and ctrl.acted == []  # the controller is not asked
    assert len(expert.acted) == len(expert.synced) == TICKS and len(ctrl.synced) == TICKS
    for r, q_label, synced in zip(recs, expert.acted, expert.synced, strict=True):
        np.testing.assert_array_equal(r.expert_q_command, q_label)
        np.testing.assert_array_equal(synced, r.q_command)  # sync gets the executed command
        if not r.held.any():  # nothing held: the safety layer passed the label through
            np.testing.assert_allclose(r.q_command, r.expert_q_command, atol=0.05)


def test_beta_draws_the_driver_once_per_episode_from_the_seed(sim) -> None:
    loop = TeleopLoop(
        sim,
        make_controller("ik"),
        make_operator("pick_place"),
        expert=make_controller("ik"),
        beta=0.5,
    )
    drivers = []
    for seed in range(40):
        loop.reset(seed)
        drivers.append(loop.expert_drives)
    again = []
    for seed in range(40):
        loop.reset(seed)
        again.append(loop.expert_drives)
    assert drivers == again  # reproducible from the seed
    assert 10 <= sum(drivers) <= 30  # Binomial(40, 0.5): outside this with p < 0.2 %


def test_bad_mixtures_are_refused(sim) -> None:
    with pytest.raises(ValueError, match=r"beta must be in \[0, 1\]"):
        TeleopLoop(sim, make_controller("ik"), make_operator("pick_place"), beta=1.5)
    with pytest.raises(ValueError, match="pass an expert"):
        TeleopLoop(sim, make_controller("ik"), make_operator("pick_place"), beta=0.5)
