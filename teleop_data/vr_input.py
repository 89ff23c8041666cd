"""VR controller input model and the per-arm clutch that turns it into hand-pose targets.

Controller poses arrive in the WebXR convention (y-up, -z forward, x right, wxyz quaternions) and
are converted to the robot's z-up, x-forward frame in exactly one place, :func:`to_robot_frame`.

Clutch (one per arm): pressing grip latches the controller pose and the *measured* hand pose;
while engaged the target is the latched hand pose moved by the controller's motion since the
latch, so the first engaged tick equals the measured hand pose and nothing jumps. Releasing grip
holds the last target. Arm index 0 is the left arm, 1 the right one, everywhere.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from teleop_data.transforms import (
    quat_conj,
    quat_mul,
    quat_normalize,
    yup_to_zup_position,
    yup_to_zup_quat,
)

Array = np.ndarray

LEFT_BUTTONS: frozenset[str] = frozenset({"X", "Y", "thumbstick"})
RIGHT_BUTTONS: frozenset[str] = frozenset({"A", "B", "thumbstick"})
VALID_BUTTONS: frozenset[str] = LEFT_BUTTONS | RIGHT_BUTTONS

# "thumbstick" exists on both hands, so ButtonEdges reports it qualified by hand.
EDGE_NAMES: frozenset[str] = frozenset({"X", "Y", "A", "B", "left_thumbstick", "right_thumbstick"})

EVENT_BUTTONS: dict[str, str] = {
    "A": "save",
    "B": "discard",
    "X": "mark_success",
    "Y": "mark_fail",
}
"""Episode controls on the controllers' face buttons (right A/B, left X/Y)."""
ESTOP_BUTTONS: frozenset[str] = frozenset({"left_thumbstick", "right_thumbstick"})
"""Either thumbstick click is the e-stop: the loop notes it (``EpisodeStatus.estop``) and
ends the episode; a session then stops, a robot's arms ramp out (weight to 0)."""

_NAN3 = np.full(3, np.nan)
_NAN4 = np.full(4, np.nan)
_NAN3.setflags(write=False)
_NAN4.setflags(write=False)


def _frozen_vec(value: object, n: int, name: str, inf_to_nan: bool = False) -> Array:
    a = np.array(value, dtype=float)  # a copy, so that the caller's array can't change it
    if a.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {a.shape}")
    if inf_to_nan:
        # inf·0 inside the frame conversion would raise numpy "invalid value" warnings every
        # tick; NaN propagates quietly and is what the safety layer rejects.
        a[np.isinf(a)] = np.nan
    a.setflags(write=False)
    return a


def _check_buttons(buttons: frozenset[str], allowed: frozenset[str], who: str) -> None:
    bad = buttons - allowed
    if bad:
        raise ValueError(f"unknown button(s) {sorted(bad)} for {who}; valid: {sorted(allowed)}")


@dataclass(frozen=True, slots=True, eq=False)
class HandInput:
    """One controller in one frame, in the WebXR convention of the device's reference space.

    ``position`` (3,) m and ``orientation`` (4,) wxyz are stored as read-only float copies; they
    may be non-finite (a bad packet; ±inf is stored as NaN), which the clutch passes on as a NaN
    target. ``grip`` and
    ``trigger`` are analog values in [0, 1]; ``buttons`` are the pressed buttons (see
    ``VALID_BUTTONS``). ``emulated_position`` is WebXR's flag for a dead-reckoned position.
    """

    position: Array
    orientation: Array
    grip: float = 0.0
    trigger: float = 0.0
    buttons: frozenset[str] = field(default_factory=frozenset)
    tracked: bool = True
    emulated_position: bool = False

    @classmethod
    def trusted(
        cls,
        position: Array,
        orientation: Array,
        grip: float,
        trigger: float,
        buttons: frozenset[str],
        tracked: bool = True,
        emulated_position: bool = False,
    ) -> HandInput:
        """Build without validation or copies, for in-process producers that already give
        fresh float arrays of the right shapes and valid buttons (the scripted operator)."""
        obj = object.__new__(cls)
        position.setflags(write=False)
        orientation.setflags(write=False)
        for name, value in (
            ("position", position),
            ("orientation", orientation),
            ("grip", grip),
            ("trigger", trigger),
            ("buttons", buttons),
            ("tracked", tracked),
            ("emulated_position", emulated_position),
        ):
            object.__setattr__(obj, name, value)
        return obj

    def __post_init__(self) -> None:
        pos = _frozen_vec(self.position, 3, "position", inf_to_nan=True)
        object.__setattr__(self, "position", pos)
        quat = _frozen_vec(self.orientation, 4, "orientation", inf_to_nan=True)
        object.__setattr__(self, "orientation", quat)
        object.__setattr__(self, "grip", float(self.grip))
        object.__setattr__(self, "trigger", float(self.trigger))
        buttons = frozenset(self.buttons)
        _check_buttons(buttons, VALID_BUTTONS, "a controller")
        object.__setattr__(self, "buttons", buttons)
        object.__setattr__(self, "tracked", bool(self.tracked))
        object.__setattr__(self, "emulated_position", bool(self.emulated_position))


@dataclass(frozen=True, slots=True, eq=False)
class ControllerFrame:
    """Both controllers at one instant: ``device_time`` s on the source's clock (e.g. XRFrame
    time), ``seq`` the source's sequence number. Left may only press X/Y/thumbstick, right
    A/B/thumbstick."""

    left: HandInput
    right: HandInput
    device_time: float
    seq: int

    def __post_init__(self) -> None:
        _check_buttons(self.left.buttons, LEFT_BUTTONS, "the left controller")
        _check_buttons(self.right.buttons, RIGHT_BUTTONS, "the right controller")
        object.__setattr__(self, "device_time", float(self.device_time))
        object.__setattr__(self, "seq", int(self.seq))

    @property
    def hands(self) -> tuple[HandInput, HandInput]:
        """(left, right)."""
        return self.left, self.right


@lru_cache(maxsize=16)
def _yaw_mats(yaw: float) -> tuple[Array, Array]:
    """(3×3 rotation about z by ``yaw`` rad, 4×4 matrix of left-multiplication by its quat)."""
    c, s = math.cos(yaw), math.sin(yaw)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    ch, sh = math.cos(yaw / 2), math.sin(yaw / 2)
    # L(q) for q = (ch, 0, 0, sh): q ⊗ p == L(q) @ p
    lq = np.array(
        [[ch, 0.0, 0.0, -sh], [0.0, ch, -sh, 0.0], [0.0, sh, ch, 0.0], [sh, 0.0, 0.0, ch]]
    )
    rz.setflags(write=False)
    lq.setflags(write=False)
    return rz, lq


def to_robot_frame(hand: HandInput, yaw_offset: float = 0.0) -> tuple[Array, Array]:
    """Controller pose in the robot's z-up, x-forward frame: (position (3,) m, quat (4,) wxyz).

    Converts from WebXR, then rotates about robot z by ``yaw_offset`` rad (the operator's heading
    relative to the robot). A zero or non-finite orientation gives an all-NaN quaternion; a
    non-finite position stays non-finite.
    """
    p = yup_to_zup_position(hand.position)
    q = yup_to_zup_quat(hand.orientation)
    if yaw_offset != 0.0:
        rz, lq = _yaw_mats(float(yaw_offset))
        p = rz @ p
        q = lq @ q
    return p, q


def _right_mul_matrix(q: Array) -> Array:
    """4×4 matrix M with ``p ⊗ q == M @ p`` for wxyz quaternions."""
    w, x, y, z = (float(v) for v in q)
    return np.array([[w, -x, -y, -z], [x, w, z, -y], [y, -z, w, x], [z, y, -x, w]])


@dataclass(frozen=True, slots=True)
class ClutchConfig:
    """Clutch parameters: grip hysteresis thresholds in [0, 1] (engage at ≥ engage_threshold,
    release at ≤ release_threshold), controller→hand ``position_scale`` (> 0), and ``yaw_offset``
    rad, the operator's heading relative to the robot about robot z."""

    engage_threshold: float = 0.6
    release_threshold: float = 0.4
    position_scale: float = 1.0
    yaw_offset: float = 0.0

    def __post_init__(self) -> None:
        for name in ("engage_threshold", "release_threshold", "position_scale", "yaw_offset"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v):
                raise ValueError(f"ClutchConfig.{name} must be a finite number, got {v!r}")
            object.__setattr__(self, name, float(v))
        if not 0.0 < self.engage_threshold <= 1.0:
            raise ValueError(
                f"ClutchConfig.engage_threshold must be in (0, 1], got {self.engage_threshold!r}"
            )
        if not 0.0 <= self.release_threshold < self.engage_threshold:
            raise ValueError(
                "ClutchConfig.release_threshold must be in [0, engage_threshold="
                f"{self.engage_threshold!r}), got {self.release_threshold!r}"
            )
        if not self.position_scale > 0.0:
            raise ValueError(
                f"ClutchConfig.position_scale must be > 0, got {self.position_scale!r}"
            )


@dataclass(frozen=True, slots=True, eq=False)
class ClutchState:
    """One arm's clutch output for one tick, robot frame.

    ``target_pos`` (3,) m and ``target_quat`` (4,) wxyz unit (read-only arrays; all-NaN on an
    engaged tick whose controller pose is non-finite, for the safety layer to reject);
    ``gripper`` closure command in [0, 1].
    """

    target_pos: Array
    target_quat: Array
    engaged: bool
    just_engaged: bool
    just_released: bool
    gripper: float


class ArmClutch:
    """Grip-clutched mapping from one controller to one hand-pose target (see module doc)."""

    def __init__(self, config: ClutchConfig | None = None) -> None:
        self.config = config if config is not None else ClutchConfig()
        self._engage = self.config.engage_threshold
        self._release = self.config.release_threshold
        self._scale = self.config.position_scale
        self._yaw = self.config.yaw_offset
        self._pos: Array | None = None  # last finite target, held while disengaged
        self._quat: Array | None = None
        self._quat_list = (1.0, 0.0, 0.0, 0.0)  # self._quat as floats, while engaged
        self._engaged = False
        self._locked_out = False  # after a tracking-loss clutch-out, until grip is released
        self._gripper = 0.0
        self._pos_offset: Array | None = None  # p_hand0 - scale * p_ctrl0
        self._quat_offset: Array | None = None  # R(q_ctrl0⁻¹ ⊗ q_hand0)

    @property
    def engaged(self) -> bool:
        return self._engaged

    @property
    def gripper(self) -> float:
        return self._gripper

    def reset(self, hand_pos: Array, hand_quat: Array, gripper: float = 0.0) -> None:
        """Disengage and hold ``hand_pos`` (3,) m, ``hand_quat`` (4,) wxyz (robot frame)."""
        pos = _frozen_vec(hand_pos, 3, "hand_pos")
        if not np.isfinite(pos).all():
            raise ValueError(f"hand_pos must be finite, got {pos}")
        quat = quat_normalize(_frozen_vec(hand_quat, 4, "hand_quat"))
        quat.setflags(write=False)
        self._pos, self._quat = pos, quat
        self._engaged = False
        self._locked_out = False
        self._gripper = min(1.0, max(0.0, float(gripper))) if math.isfinite(gripper) else 0.0
        self._pos_offset = self._quat_offset = None

    def update(self, hand: HandInput, measured_pos: Array, measured_quat: Array) -> ClutchState:
        """Advance one tick. ``hand`` is in WebXR convention; ``measured_pos`` (3,) m and
        ``measured_quat`` (4,) wxyz are the current hand pose in the robot frame, read only on
        the tick that engages. A non-finite grip counts as released."""
        if self._pos is None:
            raise RuntimeError("ArmClutch.update() called before reset()")
        trigger = hand.trigger
        if math.isfinite(trigger):
            self._gripper = 0.0 if trigger < 0.0 else 1.0 if trigger > 1.0 else trigger
        grip = hand.grip if math.isfinite(hand.grip) else 0.0

        just_engaged = just_released = False
        if self._engaged:
            if not hand.tracked:
                self._engaged, just_released, self._locked_out = False, True, True
            elif grip <= self._release:
                self._engaged, just_released = False, True
        elif self._locked_out:
            if grip <= self._release:
                self._locked_out = False
        elif grip >= self._engage and hand.tracked:
            just_engaged = self._latch(hand, measured_pos, measured_quat)
            self._engaged = just_engaged

        pos, quat = self._pos, self._quat
        if self._engaged and not just_engaged:
            p, q = to_robot_frame(hand, self._yaw)
            tp = self._pos_offset + (p if self._scale == 1.0 else self._scale * p)
            x, y, z = tp.tolist()
            if math.isfinite(x + y + z) and not math.isnan(q[0]):  # q: all-NaN or all-finite
                tq = self._quat_offset @ q
                # Keep the target's sign continuous for consumers (q and -q are one rotation).
                a, b, c, d = tq.tolist()
                e, f, g, h = self._quat_list
                if a * e + b * f + c * g + d * h < 0.0:
                    tq = -tq
                    a, b, c, d = -a, -b, -c, -d
                tp.setflags(write=False)
                tq.setflags(write=False)
                self._pos = pos = tp
                self._quat = quat = tq
                self._quat_list = (a, b, c, d)
            else:  # pass the bad pose on for safety to reject; keep the latch and held target
                pos, quat = _NAN3, _NAN4
        return ClutchState(pos, quat, self._engaged, just_engaged, just_released, self._gripper)

    def _latch(self, hand: HandInput, measured_pos: Array, measured_quat: Array) -> bool:
        """Latch controller and measured hand pose; False (stay released) if either is bad."""
        p_c, q_c = to_robot_frame(hand, self._yaw)
        p_h = np.array(measured_pos, dtype=float)
        q_h = np.array(measured_quat, dtype=float)
        if p_h.shape != (3,) or q_h.shape != (4,):
            raise ValueError(
                f"measured pose must have shapes (3,), (4,), got {p_h.shape}, {q_h.shape}"
            )
        if not (np.isfinite(p_c).all() and np.isfinite(q_c).all() and np.isfinite(p_h).all()):
            return False
        try:
            q_h = quat_normalize(q_h)
        except ValueError:
            return False
        self._pos_offset = p_h - self._scale * p_c
        self._quat_offset = _right_mul_matrix(quat_mul(quat_conj(q_c), q_h))
        p_h.setflags(write=False)
        q_h.setflags(write=False)
        self._pos, self._quat, self._quat_list = p_h, q_h, tuple(q_h.tolist())
        return True


class BimanualClutch:
    """Two :class:`ArmClutch` (index 0 left, 1 right) driven by one :class:`ControllerFrame`."""

    def __init__(
        self, config: ClutchConfig | tuple[ClutchConfig, ClutchConfig] | None = None
    ) -> None:
        left_cfg, right_cfg = config if isinstance(config, tuple) else (config, config)
        self.arms: tuple[ArmClutch, ArmClutch] = (ArmClutch(left_cfg), ArmClutch(right_cfg))
        self._states: tuple[ClutchState, ClutchState] | None = None

    def reset(self, hand_pos: Array, hand_quat: Array) -> None:
        """Disengage both arms, holding ``hand_pos`` (2, 3) m and ``hand_quat`` (2, 4) wxyz."""
        hand_pos = np.asarray(hand_pos, dtype=float)
        hand_quat = np.asarray(hand_quat, dtype=float)
        if hand_pos.shape != (2, 3) or hand_quat.shape != (2, 4):
            raise ValueError(
                f"hand_pos/hand_quat must have shapes (2, 3), (2, 4), got "
                f"{hand_pos.shape}, {hand_quat.shape}"
            )
        for arm, p, q in zip(self.arms, hand_pos, hand_quat, strict=True):
            arm.reset(p, q)
        self._states = tuple(
            ClutchState(a._pos, a._quat, False, False, False, a.gripper) for a in self.arms
        )

    def update(
        self, frame: ControllerFrame, measured_pos: Array, measured_quat: Array
    ) -> tuple[ClutchState, ClutchState]:
        """Advance both arms one tick; ``measured_pos`` (2, 3) m, ``measured_quat`` (2, 4)."""
        left = self.arms[0].update(frame.left, measured_pos[0], measured_quat[0])
        right = self.arms[1].update(frame.right, measured_pos[1], measured_quat[1])
        self._states = (left, right)
        return self._states

    def _require_states(self) -> tuple[ClutchState, ClutchState]:
        if self._states is None:
            raise RuntimeError("BimanualClutch used before reset()")
        return self._states

    def targets(self) -> tuple[Array, Array]:
        """Latest targets: positions (2, 3) m, quaternions (2, 4) wxyz."""
        s = self._require_states()
        return np.stack([s[0].target_pos, s[1].target_pos]), np.stack(
            [s[0].target_quat, s[1].target_quat]
        )

    def engaged(self) -> Array:
        """(2,) bool."""
        s = self._require_states()
        return np.array([s[0].engaged, s[1].engaged])

    def grippers(self) -> Array:
        """(2,) closure commands in [0, 1]."""
        s = self._require_states()
        return np.array([s[0].gripper, s[1].gripper])


class ButtonEdges:
    """Rising-edge detector over both controllers' buttons, for episode controls.

    Reports names from ``EDGE_NAMES`` (face buttons as-is, the thumbstick click as
    ``left_thumbstick`` / ``right_thumbstick``). The first frame after construction or
    :meth:`reset` only sets the baseline, so a button already held then is not an edge.
    """

    def __init__(self) -> None:
        self._prev: frozenset[str] | None = None

    def reset(self) -> None:
        self._prev = None

    def update(self, frame: ControllerFrame) -> frozenset[str]:
        """Buttons newly pressed in ``frame``."""
        now = frozenset(
            {("left_" + b if b == "thumbstick" else b) for b in frame.left.buttons}
            | {("right_" + b if b == "thumbstick" else b) for b in frame.right.buttons}
        )
        prev, self._prev = self._prev, now
        return frozenset() if prev is None else now - prev
