"""Safety layer between every arm controller (IK or learned policy) and the motor-level PD.

One :class:`SafetyLayer` serves both 7-DoF arms of the G1 (14 joints: left = joints 0..6,
right = joints 7..13; arm index 0 = left, 1 = right). Two stages, each once per control tick:

1. :meth:`SafetyLayer.check_input` gates the VR hand targets (torso frame, metres, wxyz
   quaternions) and returns, per arm, either the accepted (renormalised, workspace-clamped)
   target or the last accepted one, so that downstream sees a hold.
2. :meth:`SafetyLayer.filter_command` gates the controller's joint command: holds, joint-limit
   margin, per-tick rate bound, feed-forward torque limit. Its outputs are finite by construction.

:meth:`SafetyLayer.clip_torque` is the PD's last line before the motors.

The command gate bounds τ_ff per tick; a torque acts at every 250 Hz physics substep, where one
saturating tick can spin a light wrist past 30 rad/s. :func:`bound_feedforward` is therefore the
motion bound the simulator applies at every substep: τ_ff may only accelerate a joint as far as
its speed limit (``SafetyConfig.max_joint_speed``) allows within that substep.

Every event is logged on this module's logger (warning for holds, debug for clamps) and counted
in :attr:`SafetyLayer.counts`, once per arm and tick (once per tick for events that hold both).
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from teleop_data.transforms import quat_angle, quat_normalize

_log = logging.getLogger(__name__)

N_ARMS = 2
N_ARM_JOINTS = 7
N_JOINTS = N_ARMS * N_ARM_JOINTS
ARM_NAMES = ("left", "right")


def _readonly(a: np.ndarray) -> np.ndarray:
    # Verdicts/commands share their arrays with the layer's "last safe" state; read-only arrays
    # let us hand them out without a defensive copy per tick.
    a.setflags(write=False)
    return a


_FLAGS = [(False, False), (False, True), (True, False), (True, True)]
# Per-arm flags as read-only (2,) bool arrays, so a tick never allocates one.
_ARM_FLAGS = {f: _readonly(np.array(f)) for f in _FLAGS}
# Masks over the stacked (28,) command [q_target (14,), tau_ff (14,)] selecting held arms.
_HOLD_MASKS = {f: _readonly(np.tile(np.repeat(np.array(f), N_ARM_JOINTS), 2)) for f in _FLAGS}


def _config_scalar(name: str, value: object, *, allow_zero: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ValueError(f"SafetyConfig.{name} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"SafetyConfig.{name} must be finite, got {v!r}")
    if allow_zero and v < 0.0:
        raise ValueError(f"SafetyConfig.{name} must be >= 0, got {v!r}")
    if not allow_zero and v <= 0.0:
        raise ValueError(f"SafetyConfig.{name} must be > 0, got {v!r}")
    return v


def _config_vec3(name: str, value: object) -> tuple[float, float, float]:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"SafetyConfig.{name} must be 3 numbers, got {value!r}") from None
    if a.shape != (3,):
        raise ValueError(f"SafetyConfig.{name} must have shape (3,), got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"SafetyConfig.{name} must be finite, got {a.tolist()!r}")
    return (float(a[0]), float(a[1]), float(a[2]))


@dataclass(frozen=True)
class SafetyConfig:
    """Thresholds of the safety layer. Frozen: the layer derives constants from it once."""

    stale_timeout_s: float = 0.1  # hold both arms when the device time stalls this long (s)
    max_pos_jump_m: float = 0.06  # per-tick hand target jump limit (m)
    max_rot_jump_deg: float = 25.0  # per-tick hand orientation jump limit (deg)
    quat_norm_tol: float = 1e-3  # |‖q‖ − 1| above this rejects; below it is renormalised
    workspace_lo: tuple[float, float, float] = (-0.2, -0.7, -0.6)  # torso frame box (m)
    workspace_hi: tuple[float, float, float] = (0.75, 0.7, 0.6)
    joint_margin: float = 0.02  # q_target kept this far inside the joint limits (rad)
    max_step_rad: float = 0.15  # per-tick bound on the q_target change (rad)
    max_joint_speed: float = 10.0
    """rad/s: τ_ff may not drive a joint faster than this (bounded at every physics substep by
    :func:`bound_feedforward`; above the 7.5 rad/s the per-tick target bound allows)."""

    def __post_init__(self) -> None:
        for name in ("stale_timeout_s", "max_pos_jump_m", "max_rot_jump_deg", "quat_norm_tol"):
            object.__setattr__(self, name, _config_scalar(name, getattr(self, name)))
        object.__setattr__(
            self, "joint_margin", _config_scalar("joint_margin", self.joint_margin, allow_zero=True)
        )
        object.__setattr__(self, "max_step_rad", _config_scalar("max_step_rad", self.max_step_rad))
        object.__setattr__(
            self, "max_joint_speed", _config_scalar("max_joint_speed", self.max_joint_speed)
        )
        if self.max_rot_jump_deg > 180.0:
            raise ValueError(
                f"SafetyConfig.max_rot_jump_deg must be <= 180, got {self.max_rot_jump_deg!r}"
            )
        if self.quat_norm_tol >= 1.0:  # would let a zero quaternion through
            raise ValueError(f"SafetyConfig.quat_norm_tol must be < 1, got {self.quat_norm_tol!r}")
        lo = _config_vec3("workspace_lo", self.workspace_lo)
        hi = _config_vec3("workspace_hi", self.workspace_hi)
        for axis, (a, b) in zip("xyz", zip(lo, hi, strict=True), strict=True):
            if not a < b:
                raise ValueError(
                    f"SafetyConfig.workspace_lo must be < workspace_hi on every axis, "
                    f"got {axis}: lo={a!r} >= hi={b!r}"
                )
        object.__setattr__(self, "workspace_lo", lo)
        object.__setattr__(self, "workspace_hi", hi)


@dataclass(frozen=True, eq=False)
class InputVerdict:
    """Result of :meth:`SafetyLayer.check_input`; arrays are read-only.

    ok: (2,) bool, True where the arm's new target was accepted.
    target_pos: (2, 3) m, torso frame; target_quat: (2, 4) unit wxyz. For a rejected arm these
    are its last accepted target (a hold).
    reasons: human-readable reasons, e.g. ``"left: pose jump 0.120 m > 0.060 m"``.
    """

    ok: np.ndarray
    target_pos: np.ndarray
    target_quat: np.ndarray
    reasons: tuple[str, ...]


@dataclass(frozen=True, eq=False)
class SafeCommand:
    """Result of :meth:`SafetyLayer.filter_command`; arrays are read-only and always finite.

    q_target: (14,) rad; tau_ff: (14,) N·m; held: (2,) bool, True where the arm was held on its
    last safe command (by the caller or because its command was non-finite).
    """

    q_target: np.ndarray
    tau_ff: np.ndarray
    held: np.ndarray
    reasons: tuple[str, ...]


def _as_shaped(name: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got shape {a.shape}")
    return a


class SafetyLayer:
    """Input and output gating for both arms; call :meth:`reset` before the first tick.

    Args:
        config: thresholds.
        q_lower, q_upper: (14,) joint limits (rad); the commanded range is
            ``[q_lower + joint_margin, q_upper - joint_margin]``.
        tau_limit: (14,) positive feed-forward torque limits (N·m).
    """

    def __init__(
        self,
        config: SafetyConfig,
        q_lower: np.ndarray,
        q_upper: np.ndarray,
        tau_limit: np.ndarray,
    ) -> None:
        self.config = config
        ql = _as_shaped("SafetyLayer q_lower", q_lower, (N_JOINTS,))
        qu = _as_shaped("SafetyLayer q_upper", q_upper, (N_JOINTS,))
        tl = _as_shaped("SafetyLayer tau_limit", tau_limit, (N_JOINTS,))
        for name, a in (("q_lower", ql), ("q_upper", qu), ("tau_limit", tl)):
            if not np.isfinite(a).all():
                raise ValueError(f"SafetyLayer {name} must be finite, got {a.tolist()!r}")
        if (tl <= 0).any():
            raise ValueError(
                f"SafetyLayer tau_limit must be > 0, got {tl.tolist()!r} "
                f"(joints {np.flatnonzero(tl <= 0).tolist()})"
            )
        m = config.joint_margin
        bad = np.flatnonzero(ql + m > qu - m)
        if bad.size:
            raise ValueError(
                f"SafetyLayer needs q_lower + joint_margin <= q_upper - joint_margin "
                f"(joint_margin={m!r}); violated at joints {bad.tolist()}"
            )
        self._q_lo = _readonly(ql + m)
        self._q_hi = _readonly(qu - m)
        self._tau_hi = _readonly(tl.copy())
        self._tau_lo = _readonly(-tl)
        # The output stage works on the stacked command [q_target, tau_ff] (28,): one numpy call
        # per step instead of two (each costs ~1 µs of dispatch on 14 numbers). tau_ff has no
        # rate bound, hence the infinite step.
        self._cmd_lo = _readonly(np.concatenate([self._q_lo, self._tau_lo]))
        self._cmd_hi = _readonly(np.concatenate([self._q_hi, self._tau_hi]))
        self._cmd_step = _readonly(
            np.concatenate([np.full(N_JOINTS, config.max_step_rad), np.full(N_JOINTS, np.inf)])
        )
        self._step = config.max_step_rad
        self._qtol = config.quat_norm_tol
        self._ws_lo = config.workspace_lo
        self._ws_hi = config.workspace_hi
        self._max_jump = config.max_pos_jump_m
        # |<q_new, q_last>| >= cos(θ_max / 2)  <=>  geodesic angle <= θ_max, without an arccos.
        self._min_rot_dot = math.cos(math.radians(config.max_rot_jump_deg) / 2.0)

        self.counts: Counter[str] = Counter()
        self._holding_before: set[tuple[str, str]] = set()
        self._holding_now: set[tuple[str, str]] = set()
        self._ready = False
        # Last accepted hand targets, as nested lists (read by the scalar per-tick path) and as
        # read-only arrays (handed out in verdicts).
        self._last_pos_l: list[list[float]] = [[0.0, 0.0, 0.0]] * N_ARMS
        self._last_quat_l: list[list[float]] = [[1.0, 0.0, 0.0, 0.0]] * N_ARMS
        self._last_pos = _readonly(np.array(self._last_pos_l))
        self._last_quat = _readonly(np.array(self._last_quat_l))
        # Last safe command [q_target (14,), tau_ff (14,)], read-only; SafeCommand holds views.
        self._last_cmd = _readonly(np.zeros(2 * N_JOINTS))
        self._frame_time: float | None = None  # last device time that passed the clock checks
        self._t_fresh = 0.0  # t_now at which the device time last advanced

    # ------------------------------------------------------------------ state

    def reset(
        self, q: np.ndarray, target_pos: np.ndarray, target_quat: np.ndarray, t: float
    ) -> None:
        """Latch the current state as safe; call on start-up and after any e-stop.

        q: (14,) rad, the measured joints; becomes the last safe q_target (clipped into the
        commanded range, so the per-tick bound can always be met), with tau_ff = 0.
        target_pos: (2, 3) m, target_quat: (2, 4) wxyz: the last accepted hand targets (clamped
        into the workspace and normalised, like any accepted target).
        t: s, the control clock now. Also forgets the device clock, so a restarted device
        (whose time went backwards, which holds both arms) is accepted again after a reset.
        Raises ValueError for non-finite or mis-shaped inputs or a zero quaternion.
        """
        qa = _as_shaped("reset q", q, (N_JOINTS,))
        pos = _as_shaped("reset target_pos", target_pos, (N_ARMS, 3))
        quat = _as_shaped("reset target_quat", target_quat, (N_ARMS, 4))
        t = float(t)
        for name, a in (("q", qa), ("target_pos", pos), ("target_quat", quat)):
            if not np.isfinite(a).all():
                raise ValueError(f"reset {name} must be finite, got {a.tolist()!r}")
        if not math.isfinite(t):
            raise ValueError(f"reset t must be finite, got {t!r}")
        quat = np.stack([quat_normalize(quat[0]), quat_normalize(quat[1])])
        pos = np.minimum(np.maximum(pos, self._ws_lo), self._ws_hi)
        self._set_targets(pos.tolist(), quat.tolist())
        q_safe = np.minimum(np.maximum(qa, self._q_lo), self._q_hi)
        self._last_cmd = _readonly(np.concatenate([q_safe, np.zeros(N_JOINTS)]))
        self._frame_time = None
        self._t_fresh = t
        self._ready = True

    def rebase(self, arm: int, pos: np.ndarray, quat: np.ndarray) -> bool:
        """Re-latch arm's reference target to ``pos`` (3,) m / ``quat`` (4,) wxyz.

        The jump check compares each new target with the last *accepted* one, so once an arm is
        held and the operator's target drifts more than the jump limit away, that arm would stay
        held forever. The clutch calls this on re-engage with the target it is about to send
        (which should match where the hand is now: this step itself is not jump-checked, only
        the joint-space rate bound of :meth:`filter_command` still applies).
        Returns False (reference unchanged, warning logged) for a non-finite position or a
        non-unit quaternion; ``pos`` is clamped into the workspace.
        """
        if arm not in (0, 1):
            raise ValueError(f"rebase arm must be 0 (left) or 1 (right), got {arm!r}")
        self._require_ready("rebase")
        p = _as_shaped("rebase pos", pos, (3,))
        q = _as_shaped("rebase quat", quat, (4,))
        n = math.hypot(*q.tolist())  # nan/inf for non-finite input, no overflow for huge
        if not (np.isfinite(p).all() and abs(n - 1.0) <= self._qtol):
            _log.warning(
                "%s: rebase refused: pos %s, quat %s (norm %s)",
                ARM_NAMES[arm],
                p.tolist(),
                q.tolist(),
                n,
            )
            return False
        new_pos = list(self._last_pos_l)
        new_quat = list(self._last_quat_l)
        new_pos[arm] = np.minimum(np.maximum(p, self._ws_lo), self._ws_hi).tolist()
        new_quat[arm] = (q / n).tolist()
        self._set_targets(new_pos, new_quat)
        return True

    def _set_targets(self, pos: list[list[float]], quat: list[list[float]]) -> None:
        """Replace the last accepted targets: pos (2, 3), quat (2, 4) as nested lists."""
        self._last_pos_l = pos
        self._last_quat_l = quat
        self._last_pos = _readonly(np.array(pos))
        self._last_quat = _readonly(np.array(quat))

    def _require_ready(self, what: str) -> None:
        if not self._ready:
            raise RuntimeError(f"SafetyLayer.reset() must be called before {what}()")

    def _hold(self, reasons: list[str], kind: str, msg: str) -> None:
        self.counts[kind] += 1
        reasons.append(msg)
        # Warn when a hold starts; while the same hold lasts (a stalled stream is 50 ticks a
        # second) it goes to debug, and the counters still see every tick.
        key = (kind, msg.split(":", 1)[0])
        self._holding_now.add(key)
        if key in self._holding_before:
            _log.debug("%s", msg)
        else:
            _log.warning("%s", msg)

    def _end_hold_tick(self) -> None:
        self._holding_before, self._holding_now = self._holding_now, set()

    def _clamp(self, reasons: list[str], kind: str, msg: str) -> None:
        self.counts[kind] += 1
        reasons.append(msg)
        _log.debug("%s", msg)

    # ------------------------------------------------------------------ input gating

    def check_input(
        self,
        t_now: float,
        frame_time: float | None,
        target_pos: np.ndarray,
        target_quat: np.ndarray,
    ) -> InputVerdict:
        """Gate this tick's hand targets (call once per control tick).

        t_now: s, control clock. frame_time: s, device time of the newest controller frame
        received, or None if none ever arrived. target_pos: (2, 3) m, torso frame.
        target_quat: (2, 4) wxyz.

        Holds both arms when no frame has arrived, the clocks are non-finite, the device time
        went backwards, or it has not advanced for more than ``stale_timeout_s`` of t_now.
        Holds one arm for a non-finite or non-unit quaternion, a non-finite position, or a jump
        from its last accepted target. The jump is measured after workspace clamping, so an
        operator who leaves the box is not held for it (the target slides along the boundary).
        """
        self._require_ready("check_input")
        self._end_hold_tick()
        pos = _as_shaped("check_input target_pos", target_pos, (N_ARMS, 3))
        quat = _as_shaped("check_input target_quat", target_quat, (N_ARMS, 4))
        reasons: list[str] = []

        clock = self._check_clock(t_now, frame_time)
        if clock is not None:
            self._hold(reasons, clock[0], "both: " + clock[1])
            return InputVerdict(
                _ARM_FLAGS[False, False], self._last_pos, self._last_quat, tuple(reasons)
            )

        # Seven numbers per arm: Python float arithmetic is several times faster than numpy's
        # per-call dispatch here, and never emits overflow/invalid warnings on inf/NaN input.
        p_in = pos.tolist()
        q_in = quat.tolist()
        new_pos = [self._last_pos_l[0], self._last_pos_l[1]]
        new_quat = [self._last_quat_l[0], self._last_quat_l[1]]
        accepted = [False, False]
        for arm in (0, 1):
            gated = self._gate_arm(arm, p_in[arm], q_in[arm], reasons)
            if gated is not None:
                new_pos[arm], new_quat[arm] = gated
                accepted[arm] = True

        if accepted[0] or accepted[1]:
            self._set_targets(new_pos, new_quat)
        ok = _ARM_FLAGS[accepted[0], accepted[1]]
        return InputVerdict(ok, self._last_pos, self._last_quat, tuple(reasons))

    def _check_clock(self, t_now: float, frame_time: float | None) -> tuple[str, str] | None:
        """(kind, reason) if both arms must hold for a clock problem, else None."""
        if frame_time is None:
            return "stale", "no controller frame received yet"
        ft = float(frame_time)
        t = float(t_now)
        if not (math.isfinite(ft) and math.isfinite(t)):
            return "nonfinite", f"non-finite clock (t_now={t!r}, frame_time={ft!r})"
        last = self._frame_time
        if last is not None and ft < last:
            return "time_backwards", f"device time went backwards ({ft:.4f} s < {last:.4f} s)"
        if last is None or ft > last:
            self._frame_time = ft
            self._t_fresh = t
        age = t - self._t_fresh
        if age > self.config.stale_timeout_s:
            return "stale", (
                f"stale input: no new frame for {age:.3f} s > {self.config.stale_timeout_s:.3f} s"
            )
        return None

    def _gate_arm(
        self, arm: int, p: list[float], q: list[float], reasons: list[str]
    ) -> tuple[list[float], list[float]] | None:
        """(clamped pos, unit quat) if arm's target passes, else None (reasons appended)."""
        name = ARM_NAMES[arm]
        x, y, z = p
        w, a, b, c = q
        isf = math.isfinite
        if not (isf(x) and isf(y) and isf(z) and isf(w) and isf(a) and isf(b) and isf(c)):
            p_ok = isf(x) and isf(y) and isf(z)
            q_ok = isf(w) and isf(a) and isf(b) and isf(c)
            what = " and ".join(
                label for label, good in (("position", p_ok), ("quaternion", q_ok)) if not good
            )
            self._hold(reasons, "nonfinite", f"{name}: non-finite {what} (pos={p}, quat={q})")
            return None
        n = math.hypot(w, a, b, c)  # hypot: no overflow for huge components
        if not abs(n - 1.0) <= self._qtol:
            msg = "zero quaternion" if n == 0.0 else f"quaternion norm {n:.6g} is not unit"
            self._hold(reasons, "bad_quat", f"{name}: {msg} (tol {self._qtol:g})")
            return None
        qn = [w / n, a / n, b / n, c / n]
        lo, hi = self._ws_lo, self._ws_hi
        pc = [min(max(x, lo[0]), hi[0]), min(max(y, lo[1]), hi[1]), min(max(z, lo[2]), hi[2])]

        lp = self._last_pos_l[arm]
        lq = self._last_quat_l[arm]
        jump = math.dist(pc, lp)
        dot = abs(qn[0] * lq[0] + qn[1] * lq[1] + qn[2] * lq[2] + qn[3] * lq[3])
        held = False
        if jump > self._max_jump:
            self._hold(
                reasons, "pos_jump", f"{name}: pose jump {jump:.3f} m > {self._max_jump:.3f} m"
            )
            held = True
        if dot < self._min_rot_dot:
            ang = math.degrees(quat_angle(np.array(qn), np.array(lq)))
            self._hold(
                reasons,
                "rot_jump",
                f"{name}: rotation jump {ang:.1f} deg > {self.config.max_rot_jump_deg:.1f} deg",
            )
            held = True
        if held:
            return None
        if pc != p:
            self._clamp(
                reasons,
                "workspace_clamp",
                f"{name}: position clamped to workspace "
                f"({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) -> ({pc[0]:.3f}, {pc[1]:.3f}, {pc[2]:.3f})",
            )
        return pc, qn

    # ------------------------------------------------------------------ output gating

    def filter_command(
        self,
        q_target: np.ndarray,
        tau_ff: np.ndarray,
        q_measured: np.ndarray,
        hold: np.ndarray | None = None,
    ) -> SafeCommand:
        """Gate this tick's joint command (call once per control tick).

        q_target: (14,) rad; tau_ff: (14,) N·m; q_measured: (14,) rad (shape-checked only, kept
        so a tracking-error check can land without changing callers); hold: (2,) bool, True
        holds that arm on its last safe command (e.g. ``~verdict.ok``; not logged again).
        An arm with any non-finite q_target/tau_ff entry is held too. Otherwise q_target is
        clipped into the commanded range and to within ``max_step_rad`` of the last safe
        q_target, and tau_ff to ±tau_limit.
        """
        self._require_ready("filter_command")
        q = _as_shaped("filter_command q_target", q_target, (N_JOINTS,))
        tau = _as_shaped("filter_command tau_ff", tau_ff, (N_JOINTS,))
        _as_shaped("filter_command q_measured", q_measured, (N_JOINTS,))
        if hold is None:
            held = [False, False]
        else:
            h = np.asarray(hold, dtype=bool)
            if h.shape != (N_ARMS,):
                raise ValueError(f"filter_command hold must have shape (2,), got shape {h.shape}")
            held = h.tolist()
        reasons: list[str] = []
        last = self._last_cmd
        cmd = np.concatenate((q, tau))

        if not np.isfinite(cmd).all():
            fin = np.isfinite(cmd).reshape(2, N_ARMS, N_ARM_JOINTS).all(axis=(0, 2))
            for arm in (0, 1):
                if not fin[arm]:
                    held[arm] = True
                    self._hold(
                        reasons,
                        "nonfinite_command",
                        f"{ARM_NAMES[arm]}: non-finite command, holding last safe "
                        f"(q_target={_arm(q, arm)}, tau_ff={_arm(tau, arm)})",
                    )
            # Keep NaN/inf out of the arithmetic below (no FP warnings); those arms are held.
            cmd = np.where(np.isfinite(cmd), cmd, last)

        # Joint range, rate bound and torque limit in one clip. last[:14] lies inside the joint
        # range (reset clips it, and every output is inside), so the interval is never empty.
        lo = np.maximum(self._cmd_lo, last - self._cmd_step)
        hi = np.minimum(self._cmd_hi, last + self._cmd_step)
        out = np.minimum(np.maximum(cmd, lo), hi)
        held_key = (held[0], held[1])
        if held_key != (False, False):
            held_mask = _HOLD_MASKS[held_key]
            if ((out != cmd) & ~held_mask).any():
                self._report_clips(cmd, out, held, reasons)
            out = np.where(held_mask, last, out)
        elif (out != cmd).any():
            self._report_clips(cmd, out, held, reasons)

        if np.isfinite(out).all():
            self._last_cmd = out = _readonly(out)
        else:
            # Unreachable unless the layer's own state is corrupted; the motors still get finite.
            self.counts["nonfinite_command"] += 1
            msg = "both: non-finite safe command computed, holding last safe"
            reasons.append(msg)
            _log.error("%s", msg)
            out, held_key = last, (True, True)
        return SafeCommand(out[:N_JOINTS], out[N_JOINTS:], _ARM_FLAGS[held_key], tuple(reasons))

    def _report_clips(
        self, cmd: np.ndarray, out: np.ndarray, held: list[bool], reasons: list[str]
    ) -> None:
        """Count and log which clips changed cmd (28,) into out (28,) for the non-held arms."""
        q, q_out = cmd[:N_JOINTS], out[:N_JOINTS]
        q_joint = np.minimum(np.maximum(q, self._q_lo), self._q_hi)
        per_arm = (N_ARMS, N_ARM_JOINTS)
        joint = (q_joint != q).reshape(per_arm).sum(axis=1)
        rate = (q_out != q_joint).reshape(per_arm).sum(axis=1)
        torque = (out[N_JOINTS:] != cmd[N_JOINTS:]).reshape(per_arm).sum(axis=1)
        for arm in (0, 1):
            if held[arm]:
                continue
            name = ARM_NAMES[arm]
            if joint[arm]:
                self._clamp(
                    reasons,
                    "joint_clip",
                    f"{name}: q_target clipped to joint limits - margin on {joint[arm]} joint(s)",
                )
            if rate[arm]:
                self._clamp(
                    reasons,
                    "rate_clip",
                    f"{name}: q_target rate-limited to {self._step:.3f} rad/tick "
                    f"on {rate[arm]} joint(s)",
                )
            if torque[arm]:
                self._clamp(
                    reasons,
                    "torque_clip",
                    f"{name}: tau_ff clipped to the torque limit on {torque[arm]} joint(s)",
                )

    def clip_torque(self, tau: np.ndarray) -> np.ndarray:
        """(14,) N·m torque clipped to ±tau_limit, non-finite entries mapped to 0 (PD last line)."""
        t = _as_shaped("clip_torque tau", tau, (N_JOINTS,))
        if not np.isfinite(t).all():
            finite = np.isfinite(t)
            self.counts["nonfinite_command"] += 1
            _log.warning(
                "clip_torque: non-finite torque at joints %s -> 0",
                np.flatnonzero(~finite).tolist(),
            )
            t = np.where(finite, t, 0.0)
        out = np.minimum(np.maximum(t, self._tau_lo), self._tau_hi)
        if (out != t).any():
            self.counts["torque_clip"] += 1
            _log.debug("clip_torque: torque clipped to the limit")
        return out


FF_SPEED_MARGIN = 0.5
"""Fraction of a joint's headway to the speed limit that τ_ff may close in one physics step."""
FF_BRAKE_GAIN = 4.0
"""Past the limit, τ_ff brakes with this many times ``I / dt`` per rad/s of excess (a quarter
of the excess removed in one substep by τ_ff alone), saturating at the torque limit."""


def bound_feedforward(
    tau_ff: np.ndarray,
    qd: np.ndarray,
    inv_inertia: np.ndarray,
    tau_limit: np.ndarray,
    max_speed: float,
    dt: float,
) -> np.ndarray:
    """τ_ff (..., 14) N·m bounded by what the joint velocities ``qd`` (..., 14) rad/s allow over
    one physics step of ``dt`` s. ``inv_inertia`` (..., 2, 7, 7): per arm, the arm block of the
    inverse joint-space inertia (``M⁻¹``, kg⁻¹·m⁻²), so that the velocity change τ_ff alone
    causes, ``dt · M⁻¹ τ``, includes the coupling between the arm's joints.

    Per arm, τ_ff is scaled down (never up, never turned) until no joint's velocity change
    closes more than ``FF_SPEED_MARGIN`` of its headway to ``±max_speed`` in the direction it
    pushes (so braking is kept, up to the headway the other way); then each joint past the
    limit has τ_ff clipped to brake it (``FF_BRAKE_GAIN``). A zero τ_ff below the limit passes
    unchanged.
    """
    lead = tau_ff.shape[:-1]
    tau = tau_ff.reshape(*lead, 2, 7)
    v = qd.reshape(*lead, 2, 7)
    dv = dt * np.einsum("...ij,...j->...i", inv_inertia, tau)
    head_up = FF_SPEED_MARGIN * np.maximum(max_speed - v, 0.0)
    head_down = FF_SPEED_MARGIN * np.maximum(max_speed + v, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        room = np.where(dv > 0.0, head_up / dv, np.where(dv < 0.0, head_down / -dv, np.inf))
    scale = np.minimum(1.0, room.min(axis=-1, keepdims=True))
    out = tau * scale
    diag = np.diagonal(inv_inertia, axis1=-2, axis2=-1)  # 1 / effective inertia
    k = FF_BRAKE_GAIN / (diag * dt)
    lim = tau_limit.reshape(2, 7)
    over_up, over_down = v - max_speed, -max_speed - v
    out = np.where(over_up > 0.0, np.minimum(out, -np.minimum(k * over_up, lim)), out)
    out = np.where(over_down > 0.0, np.maximum(out, np.minimum(k * over_down, lim)), out)
    return out.reshape(tau_ff.shape)


class ArmInertia:
    """The arm blocks of ``M⁻¹`` from MuJoCo's sparse inertia (``MjData.M``, CSR by
    ``M_rownnz`` / ``M_rowadr`` / ``M_colind``), for :func:`bound_feedforward`.

    Each arm with its gripper is one kinematic tree off the fixed torso, so ``M`` is block
    diagonal by tree and the arm block of ``M⁻¹`` is the arm part of the tree block's inverse.
    """

    def __init__(self, model, arm_dofs: np.ndarray) -> None:
        rows = np.repeat(np.arange(model.nv), model.M_rownnz)
        cols = np.asarray(model.M_colind)
        self._blocks = []  # per arm: (entries of M in the tree block, their rows, cols), pick
        for k in range(2):
            dofs = np.asarray(arm_dofs[7 * k : 7 * k + 7])
            tree = np.flatnonzero(model.dof_treeid == model.dof_treeid[dofs[0]])
            where = np.full(model.nv, -1)
            where[tree] = np.arange(tree.size)
            inside = (where[rows] >= 0) & (where[cols] >= 0)
            entries = np.flatnonzero(inside)
            self._blocks.append(
                (
                    entries,
                    where[rows[entries]],
                    where[cols[entries]],
                    tree.size,
                    np.searchsorted(tree, dofs),
                )
            )

    def inverse(self, m_csr: np.ndarray) -> np.ndarray:
        """``m_csr`` (..., nM) → (..., 2, 7, 7)."""
        lead = m_csr.shape[:-1]
        out = np.empty((*lead, 2, 7, 7))
        for k, (entries, r, c, size, pick) in enumerate(self._blocks):
            block = np.zeros((*lead, size, size))
            vals = m_csr[..., entries]
            block[..., r, c] = vals
            block[..., c, r] = vals
            inv = np.linalg.inv(block)
            out[..., k, :, :] = inv[..., pick[:, None], pick[None, :]]
        return out


def _arm(a: np.ndarray, arm: int) -> list[float]:
    return a[arm * N_ARM_JOINTS : (arm + 1) * N_ARM_JOINTS].tolist()
