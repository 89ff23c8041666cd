"""Issue #14, 1 in the loop: one frame whose device time leaps years ahead must not become the
safety layer's clock (every later frame would then be "time went backwards": arms held and the
episode controls ignored for the rest of the episode), whatever input source sent it."""

from __future__ import annotations

import logging

import pytest

from teleop_data.vr_input import ControllerFrame


class LeapingOperator:
    """The pick-place operator, except that frame ``at`` carries device time ``leap`` s."""

    def __init__(self, at: int, leap: float) -> None:
        from teleop_data.operators import make_operator

        self.inner = make_operator("pick_place")
        self.at, self.leap, self.n = at, leap, 0

    def reset(self, scene, rng) -> None:
        self.inner.reset(scene, rng)
        self.n = 0

    def poll(self, t, scene) -> list[ControllerFrame]:
        out = []
        for f in self.inner.poll(t, scene):
            if self.n == self.at:
                f = ControllerFrame(f.left, f.right, self.leap, f.seq)
            out.append(f)
            self.n += 1
        return out


@pytest.fixture(scope="module")
def rig():
    from teleop_data.controllers import make_controller
    from teleop_data.sim import TeleopSim

    logging.getLogger("teleop_data.safety").setLevel(logging.ERROR)
    return TeleopSim("pick_place"), make_controller("ik")


@pytest.mark.parametrize("leap", [1e9, 2e10, float("inf")])
def test_a_device_time_leap_is_dropped_and_the_episode_goes_on(rig, leap) -> None:
    from teleop_data.loop import TeleopLoop

    sim, ctrl = rig
    loop = TeleopLoop(sim, ctrl, LeapingOperator(at=60, leap=leap))
    loop.reset(0)
    recs = [loop.tick() for _ in range(200)]
    seen = [f.device_time for r in recs for f in r.frames]
    assert max(seen) < 10.0  # the leaping frame never reached the clutch, safety or recorder
    noted = [r for r in recs if any("device time" in why for why in r.reasons)]
    assert len(noted) == 1 and loop.status.frames_dropped == 1
    late = recs[100:]
    assert not any(r.held.all() for r in late), [r.reasons for r in late if r.held.all()]
    assert any(r.engaged.any() for r in late)


def test_frames_that_keep_to_the_clock_all_pass(rig) -> None:
    from teleop_data.loop import TeleopLoop

    sim, ctrl = rig
    loop = TeleopLoop(sim, ctrl, LeapingOperator(at=-1, leap=0.0))
    loop.reset(0)
    recs = [loop.tick() for _ in range(100)]
    assert loop.status.frames_dropped == 0
    assert sum(len(r.frames) for r in recs) >= 100
