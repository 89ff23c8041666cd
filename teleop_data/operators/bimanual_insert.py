"""The operator for ``bimanual_insert``: both hands, rolled so the fingers close vertically,
take the rod near its ends, lift it off the supports, line it up over the slot from what they
see, and lower it in; a rod that catches on a wall is lifted and lined up again."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from teleop_data.operators.base import LEFT, RIGHT, ScriptedOperator, hand_quat

GRASP_Y_M = 0.14
"""Each hand grasps the rod this far (m) from its centre."""
APPROACH_BACK_M = 0.10
LIFT_M = 0.06
PITCH_RAD = 0.15
QUATS = {
    LEFT: hand_quat(pitch=PITCH_RAD, roll=np.pi / 2),
    RIGHT: hand_quat(pitch=PITCH_RAD, roll=-np.pi / 2),
}
SIDE = {LEFT: 1.0, RIGHT: -1.0}


class BimanualInsertOperator(ScriptedOperator):
    task = "bimanual_insert"

    def _both(self, centre: np.ndarray, offset=(0.0, 0.0, 0.0)) -> dict:
        """Palm goals for both hands around a rod centre (torso frame)."""
        return {
            k: (centre + np.array([0.0, SIDE[k] * GRASP_Y_M, 0.0]) + offset, QUATS[k])
            for k in (LEFT, RIGHT)
        }

    def script(self) -> Iterator[None]:
        arms = (LEFT, RIGHT)
        yield from self.wait(0.3)
        yield from self.engage(arms)
        for _attempt in range(3):
            seen = self.see()
            rod, _ = seen.objects.poses["rod"]
            yield from self.move(self._both(rod, (-APPROACH_BACK_M, 0.0, 0.005)))
            yield from self.maybe_regrip(arms)
            rod, _ = self.see().objects.poses["rod"]
            yield from self.move(self._both(rod), speed=0.12, overshoot=False, settle=0.6)
            yield from self.set_trigger(arms, 1.0)
            yield from self.wait(0.4)
            z0 = rod[2]
            yield from self.move(self._both(rod, (0.0, 0.0, LIFT_M)), settle=0.2)
            lifted = yield from self.wait_until(
                lambda s, z0=z0: s.objects.poses["rod"][0][2] > z0 + 0.5 * LIFT_M, timeout=0.6
            )
            if lifted:
                break
            self.note("rod not lifted: opening and trying again")
            yield from self.set_trigger(arms, 0.0)
            yield from self.move(self._both(rod, (-APPROACH_BACK_M, 0.0, 0.0)))
        seen = self.see()
        slot, _ = seen.objects.poses["slot"]
        rod, _ = seen.objects.poses["rod"]
        centre = 0.5 * (seen.hand_pos[LEFT] + seen.hand_pos[RIGHT])
        grip_offset = rod - centre  # where the rod sits relative to the hands
        clear = slot[2] + 0.05 + 0.015  # rod centre height that clears the slot walls
        above = np.array([slot[0], slot[1], clear]) - grip_offset
        yield from self.move(self._both(above))
        yield from self.maybe_regrip(arms)
        for _attempt in range(3):
            # Line the rod up over the slot from what is seen, then lower it in.
            for _ in range(3):
                seen = self.see()
                err = slot - seen.objects.poses["rod"][0]
                err[2] = 0.0
                if abs(err[0]) < 0.004:
                    break
                c = 0.5 * (self.plan_pos[LEFT] + self.plan_pos[RIGHT])
                yield from self.move(self._both(c + err), overshoot=False, settle=0.3)
            c = 0.5 * (self.plan_pos[LEFT] + self.plan_pos[RIGHT])
            depth = clear - slot[2] - 0.003
            yield from self.move(
                self._both(c - [0.0, 0.0, depth]), speed=0.06, overshoot=False, settle=0.4
            )
            inserted = yield from self.wait_until(
                lambda s: s.objects.poses["rod"][0][2] < slot[2] + 0.02, timeout=0.4
            )
            if inserted:
                break
            self.note("rod caught on the slot: lifting to line it up again")
            yield from self.move(self._both(c), overshoot=False)
        yield from self.set_trigger(arms, 0.0)
        yield from self.wait(0.5)
        c = 0.5 * (self.plan_pos[LEFT] + self.plan_pos[RIGHT])
        yield from self.move(self._both(c, (-APPROACH_BACK_M, 0.0, 0.0)), overshoot=False)
        yield from self.release(arms)
        yield from self.wait(0.3)
        yield from self.finish()
