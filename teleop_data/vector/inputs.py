"""The per-arm clutch and the input gate of the safety layer over N slots.

:class:`ClutchBatch` is N :class:`~teleop_data.vr_input.BimanualClutch` and :class:`InputGateBatch`
N :class:`~teleop_data.safety.SafetyLayer` input gates, their state held as (N, 2, ...) arrays.
The ticks that make up nearly all of an episode run over the slots in one compiled call each
(``kernels.clutch_common``, ``kernels.gate_common``): an engaged arm that stays engaged (the
clutch mapping) or a released one that stays released, and a frame that passes every check of
the gate. Every other tick of a slot, an engage, a release, a non-finite pose, a hold or a
workspace clamp, goes through that slot's own ``ArmClutch`` / ``SafetyLayer`` (state copied in
and back), so the rare branches, their logging and counters are the same code as
``record-session`` and ``evaluate`` run. The batched arithmetic repeats the per-slot one term
for term (tested bit for bit); the clutch's one general product, the quaternion offset, stays
numpy's matmul, as the per-slot clutch computes it, and the two norms below stay CPython's.

What stays a loop over slots: the gate's quaternion norm and jump distance are ``math.hypot`` /
``math.dist`` of each arm, CPython's correctly rounded vector norm that numpy has no ufunc for;
both are one ``map`` of ``math.hypot`` over the columns of the 2N arms (:func:`hypot_rows`).
"""

from __future__ import annotations

import math

import numpy as np

from teleop_data.safety import SafetyLayer
from teleop_data.transforms import _QUAT_ZUP_FROM_YUP, R_ZUP_FROM_YUP
from teleop_data.vector.kernels import clutch_common, gate_common
from teleop_data.vr_input import ArmClutch, ClutchConfig, HandInput


def robot_frame(pos: np.ndarray, quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``vr_input.to_robot_frame`` (zero yaw) of (..., 3) WebXR positions (m) and (..., 4) wxyz
    orientations: robot-frame positions and unit quaternions (w ≥ 0; all-NaN for a zero or
    non-finite orientation). The numpy form of the mapping ``kernels.clutch_common`` compiles
    (tested against ``to_robot_frame``)."""
    p = pos @ R_ZUP_FROM_YUP.T  # a signed permutation: exact, as R @ p per row
    w, x, y, z = (quat[..., i] for i in range(4))
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        n = np.sqrt(w * w + x * x + y * y + z * z)
        good = (n > 1e-12) & (n < np.inf)
        scale = np.where(w >= 0, 1.0 / n, -1.0 / n)
        q = (quat @ _QUAT_ZUP_FROM_YUP.T) * scale[..., None]
    return p, np.where(good[..., None], q, np.nan)


def hypot_rows(v: np.ndarray) -> np.ndarray:
    """(..., d) → (...,): ``math.hypot`` of each row (CPython's vector norm, the gate's), one
    ``map`` over the d columns as Python floats. ``math.dist(p, q)`` is ``math.hypot`` of the
    differences ``p − q`` (the same C doubles), so ``hypot_rows(p - q)`` gives it (tested)."""
    cols = v.reshape(-1, v.shape[-1]).T
    out = np.fromiter(map(math.hypot, *(c.tolist() for c in cols)), float, cols.shape[1])
    return out.reshape(v.shape[:-1])


class ClutchBatch:
    """N bimanual clutches (default :class:`ClutchConfig`: zero yaw offset, see the module
    docstring). State rows: held targets ``pos`` (N, 2, 3) m / ``quat`` (N, 2, 4), this tick's
    targets ``out_pos`` / ``out_quat`` (NaN where a bad pose was passed on), ``engaged``,
    ``gripper`` (N, 2)."""

    def __init__(self, n: int, config: ClutchConfig | None = None) -> None:
        self.config = config if config is not None else ClutchConfig()
        if self.config.yaw_offset != 0.0:
            raise ValueError(
                f"ClutchConfig.yaw_offset must be 0 for ClutchBatch (its batched mapping has no "
                f"yaw), got {self.config.yaw_offset}: use per-slot BimanualClutch for a "
                f"yawed clutch"
            )
        self.arms = [(ArmClutch(self.config), ArmClutch(self.config)) for _ in range(n)]
        self.pos = np.zeros((n, 2, 3))
        self.quat = np.zeros((n, 2, 4))
        self.out_pos = np.zeros((n, 2, 3))
        self.out_quat = np.zeros((n, 2, 4))
        self.engaged = np.zeros((n, 2), dtype=bool)
        self.locked = np.zeros((n, 2), dtype=bool)
        self.gripper = np.zeros((n, 2))
        self.pos_offset = np.full((n, 2, 3), np.nan)
        self.quat_offset = np.full((n, 2, 4, 4), np.nan)

    def reset(self, k: int, hand_pos: np.ndarray, hand_quat: np.ndarray) -> None:
        """``BimanualClutch.reset`` of slot k: release both arms, hold (2, 3) m / (2, 4)."""
        for a in (0, 1):
            self.arms[k][a].reset(hand_pos[a], hand_quat[a])
            self._pull(k, a)
            self.out_pos[k, a], self.out_quat[k, a] = self.pos[k, a], self.quat[k, a]

    def update(
        self,
        rows: np.ndarray,
        frame: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
        measured_pos: np.ndarray,
        measured_quat: np.ndarray,
    ) -> np.ndarray:
        """``BimanualClutch.update`` of slots ``rows`` (M,) with their newest frames ``frame`` =
        (WebXR positions (M, 2, 3), orientations (M, 2, 4), grip, trigger (M, 2)), tracked, no
        buttons; ``measured_pos`` (M, 2, 3) / ``measured_quat`` (M, 2, 4) are the hand poses.
        Returns ``just_engaged`` (M, 2) bool."""
        pos, quat, grip, trigger = frame
        c = self.config
        state = (
            self.pos, self.quat, self.out_pos, self.out_quat, self.engaged, self.locked,
            self.gripper, self.pos_offset, self.quat_offset,
        )  # fmt: skip
        done = clutch_common(
            rows, frame, state, c.engage_threshold, c.release_threshold, c.position_scale
        )
        just = np.zeros((rows.size, 2), dtype=bool)
        if done.all():
            return just
        for i, a in zip(*np.nonzero(~done), strict=True):
            hand = HandInput.trusted(
                pos[i, a].copy(), quat[i, a].copy(), float(grip[i, a]), float(trigger[i, a]),
                frozenset(),
            )  # fmt: skip
            just[i, a] = self._one(
                int(rows[i]), int(a), hand, measured_pos[i, a], measured_quat[i, a]
            )
        return just

    def _one(self, k: int, a: int, hand: HandInput, mp: np.ndarray, mq: np.ndarray) -> bool:
        """Arm a of slot k through its own ArmClutch; returns just_engaged."""
        arm = self.arms[k][a]
        self._push(k, a)
        st = arm.update(hand, mp, mq)
        self._pull(k, a)
        self.out_pos[k, a], self.out_quat[k, a] = st.target_pos, st.target_quat
        return st.just_engaged

    def _push(self, k: int, a: int) -> None:
        arm = self.arms[k][a]
        arm._pos, arm._quat = self.pos[k, a].copy(), self.quat[k, a].copy()
        arm._quat_list = tuple(self.quat[k, a].tolist())
        arm._engaged, arm._locked_out = bool(self.engaged[k, a]), bool(self.locked[k, a])
        arm._gripper = float(self.gripper[k, a])
        if arm._engaged:
            arm._pos_offset = self.pos_offset[k, a].copy()
            arm._quat_offset = self.quat_offset[k, a].copy()

    def _pull(self, k: int, a: int) -> None:
        arm = self.arms[k][a]
        self.pos[k, a], self.quat[k, a] = arm._pos, arm._quat
        self.engaged[k, a], self.locked[k, a] = arm._engaged, arm._locked_out
        self.gripper[k, a] = arm._gripper
        if arm._pos_offset is not None:
            self.pos_offset[k, a] = arm._pos_offset
            self.quat_offset[k, a] = arm._quat_offset


class InputGateBatch:
    """``SafetyLayer.check_input`` over N slots, each with its own :class:`SafetyLayer` for the
    rare ticks (see the module docstring). State rows: last accepted targets ``pos`` (N, 2, 3)
    m / ``quat`` (N, 2, 4), the device clock ``frame_time`` (N,) s (NaN: none yet) and
    ``t_fresh`` (N,) s."""

    def __init__(self, layers: list[SafetyLayer]) -> None:
        self.layers = layers
        n = len(layers)
        self.pos = np.zeros((n, 2, 3))
        self.quat = np.zeros((n, 2, 4))
        self.frame_time = np.full(n, np.nan)
        self.t_fresh = np.zeros(n)
        self._stale_holds = np.zeros(n, dtype=bool)  # a batched tick since the layer last ran
        cfg = layers[0].config
        # gate_common's thresholds: stale time s, quaternion norm tolerance, jump m, the
        # rotation jump as a minimum |dot|, the workspace box (3,) m.
        self._limits = (
            float(cfg.stale_timeout_s), float(cfg.quat_norm_tol), float(cfg.max_pos_jump_m),
            math.cos(math.radians(cfg.max_rot_jump_deg) / 2.0),
            np.array(cfg.workspace_lo, dtype=float), np.array(cfg.workspace_hi, dtype=float),
        )  # fmt: skip

    def reset(self, k: int, q: np.ndarray, pos: np.ndarray, quat: np.ndarray, t: float) -> None:
        """``SafetyLayer.reset`` of slot k."""
        self.layers[k].reset(q, pos, quat, t)
        self._pull(k)

    def rebase(self, k: int, arm: int, pos: np.ndarray, quat: np.ndarray) -> None:
        """``SafetyLayer.rebase`` of slot k's ``arm``."""
        self._push(k)
        self.layers[k].rebase(arm, pos, quat)
        self._pull(k)

    def check(
        self, rows: np.ndarray, t: np.ndarray, frame_time: np.ndarray, pos: np.ndarray,
        quat: np.ndarray,
    ) -> np.ndarray:  # fmt: skip
        """Gate slots ``rows`` (M,) at control times ``t`` (M,) s with device times
        ``frame_time`` (M,) s (NaN: no frame yet) and clutch targets ``pos`` (M, 2, 3) /
        ``quat`` (M, 2, 4). Updates ``self.pos`` / ``self.quat``; returns ok (M, 2) bool."""
        with np.errstate(invalid="ignore"):
            n = hypot_rows(quat)
            jump = hypot_rows(pos - self.pos[rows])  # math.dist's differences, then its norm
        state = (self.pos, self.quat, self.frame_time, self.t_fresh, self._stale_holds)
        common = gate_common(rows, t, frame_time, pos, quat, n, jump, state, self._limits)
        ok = np.ones((rows.size, 2), dtype=bool)
        for i in np.flatnonzero(~common).tolist():
            ok[i] = self._one(int(rows[i]), float(t[i]), float(frame_time[i]), pos[i], quat[i])
        return ok

    def _one(self, k: int, t: float, ft: float, pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
        self._push(k)
        v = self.layers[k].check_input(t, None if math.isnan(ft) else ft, pos, quat)
        self._pull(k)
        return v.ok

    def _push(self, k: int) -> None:
        layer = self.layers[k]
        layer._set_targets(self.pos[k].tolist(), self.quat[k].tolist())
        ft = float(self.frame_time[k])
        layer._frame_time = None if math.isnan(ft) else ft
        layer._t_fresh = float(self.t_fresh[k])
        if self._stale_holds[k]:  # the batched ticks since held nothing
            layer._holding_now = set()
            self._stale_holds[k] = False

    def _pull(self, k: int) -> None:
        layer = self.layers[k]
        self.pos[k], self.quat[k] = layer._last_pos, layer._last_quat
        self.frame_time[k] = np.nan if layer._frame_time is None else layer._frame_time
        self.t_fresh[k] = layer._t_fresh


__all__ = ["ClutchBatch", "InputGateBatch", "hypot_rows", "robot_frame"]
