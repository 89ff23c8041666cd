"""The operator for ``door``: left hand makes a fist and pushes the door open at its handle,
pushing harder while the door does not give, following the handle round its arc."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

from teleop_data.operators.base import LEFT, ScriptedOperator, hand_quat
from teleop_data.robot import FINGERTIP_FROM_PALM_M

STANDOFF_M = 0.05
LEAD_RAD = 0.12
"""The operator aims this far ahead of the door angle it sees."""
MAX_DEPTH_M = 0.07


def push_pose(seen, angle: float, depth: float) -> tuple[np.ndarray, np.ndarray]:
    """Palm pose that puts the fingertips ``depth`` (m) into the door at the handle, were the
    door at ``angle`` (rad); the hand points into the door."""
    hinge, _ = seen.objects.poses["hinge"]
    r = seen.objects.scalars["handle_radius"]
    # handle = hinge + r·(sin, cos, 0), then + (cos, −sin, 0)·d: the numpy products and sums
    # element by element in Python floats (the same doubles; this runs every frame of a push),
    # math's sin and cos being libm's, which numpy's float64 ones call (test_transforms).
    s, c = math.sin(angle), math.cos(angle)
    hx, hy, hz = hinge.tolist()
    d = depth - FINGERTIP_FROM_PALM_M
    pos = np.array([hx + r * s + c * d, hy + r * c + -s * d, hz + r * 0.0 + 0.0 * d])
    return pos, hand_quat(yaw=-angle)


class DoorOperator(ScriptedOperator):
    task = "door"

    def script(self) -> Iterator[None]:
        arms = (LEFT,)
        yield from self.wait(0.3)
        yield from self.engage(arms)
        yield from self.set_trigger(arms, 1.0)
        seen = self.see()
        yield from self.move({LEFT: push_pose(seen, 0.0, -STANDOFF_M)})
        yield from self.maybe_regrip(arms)
        target = seen.objects.scalars["open_angle"] + 0.05
        opened = False
        for _ in range(2):
            opened = yield from self.track(
                lambda s, t: {
                    LEFT: push_pose(
                        s,
                        s.objects.scalars["door_angle"] + LEAD_RAD,
                        min(0.01 + 0.03 * t, MAX_DEPTH_M),
                    )
                },
                until=lambda s: s.objects.scalars["door_angle"] >= target,
                timeout=6.0,
                max_speed=0.12,
            )
            if opened:
                break
            self.note("door not open yet: backing off to push again")
            seen = self.see()
            yield from self.move(
                {LEFT: push_pose(seen, seen.objects.scalars["door_angle"], -STANDOFF_M)}
            )
        seen = self.see()
        angle = seen.objects.scalars["door_angle"]
        yield from self.move({LEFT: push_pose(seen, angle, -STANDOFF_M - 0.03)}, overshoot=False)
        yield from self.release(arms)
        yield from self.wait(0.3)
        yield from self.finish()
