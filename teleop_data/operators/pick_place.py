"""The operator for ``pick_place``: right hand takes the box from the side, lifts it, puts it
down on the target and backs off; it re-tries a grasp it sees fail."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from teleop_data.operators.base import RIGHT, ScriptedOperator, hand_quat
from teleop_data.transforms import quat_to_mat, vec_norm

APPROACH_BACK_M = 0.10
LIFT_M = 0.07
PITCH_RAD = 0.15


def _yaw(q: np.ndarray) -> float:
    r = quat_to_mat(q)
    yaw = float(np.arctan2(r[1, 0], r[0, 0]))
    # The box is symmetric under quarter turns: pick the face pair closest to straight ahead.
    return (yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4


class PickPlaceOperator(ScriptedOperator):
    task = "pick_place"

    def script(self) -> Iterator[None]:
        arms = (RIGHT,)
        yield from self.wait(0.3)
        yield from self.engage(arms)
        for _attempt in range(3):
            seen = self.see()
            box_p, box_q = seen.objects.poses["box"]
            q = hand_quat(yaw=_yaw(box_q), pitch=PITCH_RAD)
            back = quat_to_mat(q)[:, 0] * APPROACH_BACK_M
            yield from self.move({RIGHT: (box_p - back + [0, 0, 0.01], q)})
            yield from self.maybe_regrip(arms)
            seen = self.see()
            box_p, _ = seen.objects.poses["box"]
            yield from self.move({RIGHT: (box_p, q)}, speed=0.12, overshoot=False, settle=0.6)
            yield from self.set_trigger(arms, 1.0)
            yield from self.wait(0.4)
            z0 = box_p[2]
            yield from self.move({RIGHT: (self.plan_pos[RIGHT] + [0, 0, LIFT_M], q)}, settle=0.2)
            lifted = yield from self.wait_until(
                lambda s, z0=z0: s.objects.poses["box"][0][2] > z0 + 0.5 * LIFT_M, timeout=0.6
            )
            if lifted:
                break
            self.note("grasp failed: box not lifted, trying again")
            yield from self.set_trigger(arms, 0.0)
            yield from self.move({RIGHT: (self.plan_pos[RIGHT] - back, q)})
        seen = self.see()
        target_p, _ = seen.objects.poses["target"]
        box_p, _ = seen.objects.poses["box"]
        hand_to_box = box_p - seen.hand_pos[RIGHT]
        carry = target_p - hand_to_box + [0, 0, LIFT_M]
        yield from self.move({RIGHT: (carry, q)})
        yield from self.maybe_regrip(arms)
        # Line the box up over the target from what is seen, then lower it.
        for _ in range(2):
            seen = self.see()
            err = target_p - seen.objects.poses["box"][0]
            err[2] = 0.0
            if vec_norm(err) < 0.01:
                break
            yield from self.move({RIGHT: (self.plan_pos[RIGHT] + err, q)}, overshoot=False)
        yield from self.move(
            {RIGHT: (self.plan_pos[RIGHT] - [0, 0, LIFT_M - 0.004], q)},
            speed=0.1,
            overshoot=False,
            settle=0.4,
        )
        yield from self.set_trigger(arms, 0.0)
        yield from self.wait(0.4)
        back = quat_to_mat(q)[:, 0] * APPROACH_BACK_M
        yield from self.move({RIGHT: (self.plan_pos[RIGHT] - back, q)}, overshoot=False)
        yield from self.move({RIGHT: (self.plan_pos[RIGHT] + [0, 0, 0.05], q)})
        yield from self.release(arms)
        yield from self.wait_until(lambda s: False, timeout=0.5)
        yield from self.finish()
