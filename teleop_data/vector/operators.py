"""N scripted operators stepped together: each one's script stays a generator of its own, the
per-frame numerics run over a leading axis.

A :class:`~teleop_data.operators.base.ScriptedOperator` spends most of a frame outside its script:
the visual correction, driving the controllers from the intended hand poses, and the tremor of
the emitted pose. :class:`OperatorBatch` keeps those arrays of all N operators in (N, ...) arrays
(each operator's attributes are views of its row, so its script reads and writes them as
before), steps every operator's script by one frame in a short Python loop, then runs those
three stages for all operators whose frame is due in numpy. The kernels below repeat the
per-operator arithmetic term for term, so a batch gives the very frames each operator's own
:meth:`~teleop_data.operators.base.ScriptedOperator.poll` gives (tested bit for bit).

What stays per operator, in Python: the frame timing (random latency and jitter from each
operator's own generator, interleaved with its script's draws), the script step, and the two
history look-ups of the visual correction (``bisect`` on its own lists).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from teleop_data.loop import EVENT_BUTTONS
from teleop_data.operators.base import ScriptedOperator
from teleop_data.sim import SceneState
from teleop_data.transforms import R_ZUP_FROM_YUP
from teleop_data.vector.spatial import norm, quat_mul

BOUND_FIELDS: tuple[tuple[str, tuple[int, ...], type], ...] = (
    ("ctrl_pos", (2, 3), float),
    ("ctrl_quat", (2, 4), float),
    ("plan_pos", (2, 3), float),
    ("plan_quat", (2, 4), float),
    ("correction", (2, 3), float),
    ("_sent_pos", (2, 3), float),
    ("_sent_quat", (2, 4), float),
    ("grip", (2,), float),
    ("trigger", (2,), float),
    ("_correcting", (2,), bool),
    ("engaged_belief", (2,), bool),
    ("tremor_f", (2, 3), float),
    ("tremor_a", (2, 3), float),
    ("tremor_phase", (2, 3), float),
)
"""The operator attributes an :class:`OperatorBatch` holds as rows: name, shape per operator."""

FACE_BUTTONS = frozenset({"X", "Y", "A", "B"})
"""The buttons a scripted operator's frames can carry (see ``ScriptedOperator._emit``)."""
_NO_BUTTONS: frozenset[str] = frozenset()


def correct(
    correction: np.ndarray,
    active: np.ndarray,
    planned: np.ndarray,
    seen: np.ndarray,
    gain: np.ndarray,
    dt: np.ndarray,
    limit: np.ndarray,
) -> np.ndarray:
    """The visual correction of M operators' arms (``ScriptedOperator._visual_correction``).

    correction, planned, seen: (M, 2, 3) m; active: (M, 2) bool, the arms that correct; gain
    (M,) 1/s, dt (M,) s, limit (M,) m. Returns the new correction (M, 2, 3): for active arms
    the old one plus ``gain · (planned − seen) · dt``, scaled back to ``limit`` when longer.
    """
    g, d, lim = gain[:, None, None], dt[:, None, None], limit[:, None]
    new = correction + g * (planned - seen) * d
    n = norm(new)  # (M, 2)
    over = n > lim
    if over.any():
        new = np.where(over[..., None], new * (lim / np.where(over, n, 1.0))[..., None], new)
    return np.where(active[..., None], new, correction)


@dataclass
class DriveState:
    """The arrays :func:`drive` reads and updates, (M, 2, ·) over M operators: intended hand
    poses ``plan_pos`` (m) / ``plan_quat`` (wxyz), ``correction`` (m), what was last sent
    ``sent_pos`` / ``sent_quat``, ``grip`` (M, 2) and the controller poses ``ctrl_pos`` (m) /
    ``ctrl_quat`` (WebXR frame)."""

    plan_pos: np.ndarray
    plan_quat: np.ndarray
    correction: np.ndarray
    sent_pos: np.ndarray
    sent_quat: np.ndarray
    grip: np.ndarray
    ctrl_pos: np.ndarray
    ctrl_quat: np.ndarray


def drive(s: DriveState) -> DriveState:
    """``ScriptedOperator._drive_controllers`` over M operators: each arm whose intended pose
    changed moves its controller (if gripped) by that change, mapped from the robot frame to
    WebXR; returns the updated state (new arrays where anything changed)."""
    want = s.plan_pos + s.correction
    changed = (want != s.sent_pos).any(axis=-1) | (s.plan_quat != s.sent_quat).any(axis=-1)
    if not changed.any():
        return s
    m, arm = np.nonzero(changed)
    out = DriveState(
        s.plan_pos, s.plan_quat, s.correction, s.sent_pos.copy(), s.sent_quat.copy(), s.grip,
        s.ctrl_pos.copy(), s.ctrl_quat.copy(),
    )  # fmt: skip
    gripped = s.grip[m, arm] > 0.5
    if gripped.any():
        gm, ga = m[gripped], arm[gripped]
        dp = want[gm, ga] - s.sent_pos[gm, ga]
        sq = s.sent_quat[gm, ga]
        conj = np.concatenate([sq[:, :1], -sq[:, 1:]], axis=1)
        dq = quat_mul(s.plan_quat[gm, ga], conj)
        # Rᵀ is a signed permutation: these products are exact, as Rᵀ @ v is per operator.
        out.ctrl_pos[gm, ga] = s.ctrl_pos[gm, ga] + dp @ R_ZUP_FROM_YUP
        dq_xr = np.concatenate([dq[:, :1], dq[:, 1:] @ R_ZUP_FROM_YUP], axis=1)
        out.ctrl_quat[gm, ga] = _normalized(quat_mul(dq_xr, s.ctrl_quat[gm, ga]))
    out.sent_pos[m, arm] = want[m, arm]
    out.sent_quat[m, arm] = s.plan_quat[m, arm]
    return out


def _normalized(q: np.ndarray) -> np.ndarray:
    """(K, 4) rows divided by their norms, as ``transforms.quat_normalize`` (which raises
    ValueError for a zero or non-finite one) does one row."""
    n = norm(q)
    bad = ~np.isfinite(n) | (n < 1e-12)
    if bad.any():
        raise ValueError(f"cannot normalise quaternion {q[bad][0]!r}: norm {n[bad][0]}")
    return q / n[:, None]


def emit(
    ctrl_pos: np.ndarray,
    ctrl_quat: np.ndarray,
    t: np.ndarray,
    tremor: tuple[np.ndarray, np.ndarray, np.ndarray],
    tremor_amp_rad: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """The controller poses M operators send at device times ``t`` (M,) s: their controllers
    ``ctrl_pos`` (M, 2, 3) m / ``ctrl_quat`` (M, 2, 4) with hand tremor (``tremor`` = frequency
    Hz, amplitude m, phase rad, each (M, 2, 3); rotational amplitude ``tremor_amp_rad`` (M,)),
    as ``ScriptedOperator._emit``. Returns positions (M, 2, 3) and quaternions (M, 2, 4)."""
    freq, amp, phase0 = tremor
    phase = 2 * np.pi * freq * t[:, None, None] + phase0
    trem = amp * np.sin(phase)
    half = (0.5 * tremor_amp_rad)[:, None, None] * np.sin(0.9 * phase[..., ::-1])
    hx, hy, hz = half[..., 0], half[..., 1], half[..., 2]
    n = np.sqrt(1.0 + hx * hx + hy * hy + hz * hz)
    rot = np.stack([1.0 / n, hx / n, hy / n, hz / n], axis=-1)
    return ctrl_pos + trem, quat_mul(rot, ctrl_quat)


@dataclass
class PolledFrames:
    """What :meth:`OperatorBatch.poll` returns, over all N operators.

    count (N,): frames that arrived this tick; events[k]: the episode controls (``"save"``, …)
    pressed in them. For rows with ``count > 0`` the newest frame: ``device_time`` (N,) s,
    WebXR controller ``pos`` (N, 2, 3) m and ``quat`` (N, 2, 4), ``grip`` / ``trigger`` (N, 2).
    """

    count: np.ndarray
    events: list[list[str]]
    device_time: np.ndarray
    pos: np.ndarray
    quat: np.ndarray
    grip: np.ndarray
    trigger: np.ndarray


class OperatorBatch:
    """N scripted operators whose per-frame numerics run batched (see the module docstring).

    Call :meth:`bind` after each ``operators[k].reset(...)``: it moves that operator's arrays into
    row k and points the operator's attributes at the row, so its script works on them in place.
    """

    def __init__(self, operators: Sequence[ScriptedOperator]) -> None:
        self.ops = list(operators)
        n = len(self.ops)
        self.rows = {name: np.zeros((n, *shape), dtype) for name, shape, dtype in BOUND_FIELDS}
        self.dt = np.zeros(n)
        self.gain = np.zeros(n)
        self.limit = np.zeros(n)
        self.amp_rad = np.zeros(n)
        self._buttons: list[frozenset[str] | None] = [None] * n

    def bind(self, k: int) -> None:
        """Adopt operator k's freshly reset state as row k (the operator then works on views)."""
        op = self.ops[k]
        for name, _, _ in BOUND_FIELDS:
            rows = self.rows[name]
            rows[k] = getattr(op, name)
            setattr(op, name, rows[k])
        c = op.config
        self.dt[k] = op.dt
        self.gain[k] = c.correction_gain
        self.limit[k] = c.correction_limit_m
        self.amp_rad[k] = c.tremor_amp_rad
        self._buttons[k] = None

    def poll(
        self, slots: Sequence[int], t: Sequence[float], scenes: Sequence[SceneState]
    ) -> PolledFrames:
        """``ScriptedOperator.poll`` of operators ``slots`` at control times ``t`` (per slot, s)
        seeing ``scenes`` (one per slot); rows outside ``slots`` report no frame."""
        n, ops = len(self.ops), self.ops
        count = [0] * n
        events: list[list[str]] = [[] for _ in range(n)]
        due = []
        for k, tk, scene in zip(slots, t, scenes, strict=True):
            op = ops[k]
            op.observe_scene(scene)
            if op.frame_due(tk):
                due.append(k)
        t_of = dict(zip(slots, t, strict=True))
        while due:
            self._frame(due)
            later = []
            for k in due:
                op = ops[k]
                count[k] += 1
                if op.pressed:
                    self._press(k, op.pressed, events[k])
                else:  # what _press does with nothing pressed: no edge
                    self._buttons[k] = _NO_BUTTONS
                op.end_frame()
                if op.frame_due(t_of[k]):
                    later.append(k)
            due = later
        return self._newest(np.array(count, dtype=np.int64), events)

    def _frame(self, due: list[int]) -> None:
        """One frame of operators ``due``: their scripts in turn, then the visual correction and
        the controller drive batched."""
        r, ops = self.rows, self.ops
        for k in due:
            ops[k].begin_frame()
            ops[k].record_plan()
        idx = np.array(due)
        active = r["_correcting"][idx] & r["engaged_belief"][idx]
        sel = active.any(axis=1)
        if sel.any():
            ks = idx[sel]
            planned, seen = zip(*(ops[k].correction_inputs() for k in ks.tolist()), strict=True)
            r["correction"][ks] = correct(
                r["correction"][ks],
                active[sel],
                np.array(planned),  # (M, 2, 3) each: np.stack's copy, without its per-item calls
                np.array(seen),
                self.gain[ks],
                self.dt[ks],
                self.limit[ks],
            )
        names = ("plan_pos", "plan_quat", "correction", "_sent_pos", "_sent_quat", "grip")
        state = DriveState(
            *(r[name][idx] for name in names), r["ctrl_pos"][idx], r["ctrl_quat"][idx]
        )
        out = drive(state)
        if out is not state:
            r["_sent_pos"][idx] = out.sent_pos
            r["_sent_quat"][idx] = out.sent_quat
            r["ctrl_pos"][idx] = out.ctrl_pos
            r["ctrl_quat"][idx] = out.ctrl_quat

    def _press(self, k: int, pressed: set[str], events: list[str]) -> None:
        """Button edges of operator k's frame (``ButtonEdges`` on its frames), as episode
        controls appended to ``events``."""
        prev = self._buttons[k]
        now = frozenset(pressed & FACE_BUTTONS) if pressed else frozenset()
        self._buttons[k] = now
        if prev is None or not now:
            return
        for b in now - prev:
            events.append(EVENT_BUTTONS[b])

    def _newest(self, count: np.ndarray, events: list[list[str]]) -> PolledFrames:
        """The newest frame of every operator with ``count > 0``, emitted batched."""
        n = len(self.ops)
        r = self.rows
        out = PolledFrames(
            count, events, np.zeros(n), np.zeros((n, 2, 3)), np.zeros((n, 2, 4)),
            np.zeros((n, 2)), np.zeros((n, 2)),
        )  # fmt: skip
        has = np.flatnonzero(count)
        if has.size:
            t = np.array([self.ops[k].t for k in has.tolist()])
            tremor = (r["tremor_f"][has], r["tremor_a"][has], r["tremor_phase"][has])
            pos, quat = emit(r["ctrl_pos"][has], r["ctrl_quat"][has], t, tremor, self.amp_rad[has])
            out.device_time[has] = t
            out.pos[has] = pos
            out.quat[has] = quat
            out.grip[has] = r["grip"][has]
            out.trigger[has] = r["trigger"][has]
        return out


__all__ = [
    "BOUND_FIELDS",
    "DriveState",
    "OperatorBatch",
    "PolledFrames",
    "correct",
    "drive",
    "emit",
]
