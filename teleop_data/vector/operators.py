"""N scripted operators stepped together: each one's script stays a generator of its own, the
per-frame numerics run over a leading axis.

A :class:`~teleop_data.operators.base.ScriptedOperator` spends most of a frame outside its script:
the visual correction, driving the controllers from the intended hand poses, and the tremor of
the emitted pose. :class:`OperatorBatch` keeps those arrays of all N operators in (N, ...) arrays
(each operator's attributes are views of its row, so its script reads and writes them as
before), steps every operator's script by one frame in a short Python loop, then runs those
three stages for all operators whose frame is due in one compiled call
(:mod:`teleop_data.vector.kernels`). The numpy kernels below (:func:`correct`,
:func:`drive_rows`, :func:`emit`) are the per-operator arithmetic term for term over a leading
axis, and the compiled ones repeat them; a batch gives the very frames each operator's own
:meth:`~teleop_data.operators.base.ScriptedOperator.poll` gives (tested bit for bit).

What stays per operator, in Python: the frame timing (random latency and jitter from each
operator's own generator, interleaved with its script's draws) and the script step. The two
history look-ups of the visual correction run in the compiled call, on copies of the histories
kept as rows (:func:`~teleop_data.vector.kernels.append_rows`, trimmed as the lists are).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from teleop_data.operators.base import HISTORY_LEN, ScriptedOperator
from teleop_data.sim import SceneState
from teleop_data.transforms import R_ZUP_FROM_YUP, norm_batch, quat_mul_batch
from teleop_data.vector.kernels import N_COLS, append_rows, emit_rows, frame_round
from teleop_data.vr_input import EVENT_BUTTONS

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
    n = norm_batch(new)  # (M, 2)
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
    WebXR; returns the updated state (:func:`drive_rows` into copies of the arrays it writes)."""
    out = DriveState(
        s.plan_pos, s.plan_quat, s.correction, s.sent_pos.copy(), s.sent_quat.copy(), s.grip,
        s.ctrl_pos.copy(), s.ctrl_quat.copy(),
    )  # fmt: skip
    drive_rows(s, np.arange(len(s.grip)), out)
    return out


def drive_rows(s: DriveState, rows: np.ndarray, dest: DriveState) -> None:
    """:func:`drive` of M operators, written in place: ``s`` holds their (M, 2, ·) arrays
    (read only), ``rows`` (M,) their rows in ``dest``'s (N, 2, ·) arrays, whose
    ``sent_pos`` / ``sent_quat`` / ``ctrl_pos`` / ``ctrl_quat`` rows it updates where an arm's
    intended pose changed (tested against the per-operator loop, and scattered into rows)."""
    want = s.plan_pos + s.correction
    any_ = np.logical_or.reduce
    changed = any_(want != s.sent_pos, axis=-1) | any_(s.plan_quat != s.sent_quat, axis=-1)
    if not changed.any():
        return
    m, arm = changed.nonzero()
    k = rows[m]
    gripped = s.grip[m, arm] > 0.5
    if gripped.any():
        gm, ga, gk = m[gripped], arm[gripped], k[gripped]
        dp = want[gm, ga] - s.sent_pos[gm, ga]
        sq = s.sent_quat[gm, ga]
        conj = np.concatenate([sq[:, :1], -sq[:, 1:]], axis=1)
        dq = quat_mul_batch(s.plan_quat[gm, ga], conj)
        # Rᵀ is a signed permutation: these products are exact, as Rᵀ @ v is per operator.
        dest.ctrl_pos[gk, ga] = s.ctrl_pos[gm, ga] + dp @ R_ZUP_FROM_YUP
        dq_xr = np.concatenate([dq[:, :1], dq[:, 1:] @ R_ZUP_FROM_YUP], axis=1)
        dest.ctrl_quat[gk, ga] = _normalized(quat_mul_batch(dq_xr, s.ctrl_quat[gm, ga]))
    dest.sent_pos[k, arm] = want[m, arm]
    dest.sent_quat[k, arm] = s.plan_quat[m, arm]


def _normalized(q: np.ndarray) -> np.ndarray:
    """(K, 4) rows divided by their norms, as ``transforms.quat_normalize`` (which raises
    ValueError for a zero or non-finite one) does one row."""
    n = norm_batch(q)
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
    return ctrl_pos + trem, quat_mul_batch(rot, ctrl_quat)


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


_FLOAT_LAYOUT: tuple[tuple[str, tuple[int, ...]], ...] = (
    ("plan_pos", (2, 3)),
    ("correction", (2, 3)),
    ("_sent_pos", (2, 3)),
    ("plan_quat", (2, 4)),
    ("_sent_quat", (2, 4)),
    ("ctrl_pos", (2, 3)),
    ("ctrl_quat", (2, 4)),
    ("grip", (2,)),
    ("trigger", (2,)),
    ("tremor_f", (2, 3)),
    ("tremor_a", (2, 3)),
    ("tremor_phase", (2, 3)),
    ("dt", ()),
    ("gain", ()),
    ("limit", ()),
    ("amp_rad", ()),
)
"""Columns of the one float row per operator (the bound float fields, then four constants):
one gather of it gives a round of frames every field, in the order the kernels read them."""
_BOOL_LAYOUT = (("_correcting", (2,)), ("engaged_belief", (2,)))


def _columns(layout: tuple[tuple[str, tuple[int, ...]], ...]) -> dict[str, slice]:
    """Each field's column slice in a row of ``layout``."""
    out, at = {}, 0
    for name, shape in layout:
        size = int(np.prod(shape, dtype=np.int64))
        out[name] = slice(at, at + size)
        at += size
    return out


_COL = _columns(_FLOAT_LAYOUT)
_BCOL = _columns(_BOOL_LAYOUT)
_KERNEL_COLS = np.array(
    [_COL[name].start for name in (
        "plan_pos", "correction", "_sent_pos", "plan_quat", "_sent_quat", "ctrl_pos",
        "ctrl_quat", "grip", "dt", "gain", "limit",
    )] + [_BCOL["_correcting"].start, _BCOL["engaged_belief"].start] + [
        _COL[name].start for name in ("tremor_f", "tremor_a", "tremor_phase", "amp_rad", "trigger")
    ],
    dtype=np.int64,
)  # fmt: skip
"""Column starts in :func:`~teleop_data.vector.kernels.frame_round`'s order."""
assert _KERNEL_COLS.size == N_COLS


class OperatorBatch:
    """N scripted operators whose per-frame numerics run batched (see the module docstring).

    Call :meth:`bind` after each ``operators[k].reset(...)``: it moves that operator's arrays into
    row k and points the operator's attributes at the row, so its script works on them in place.
    The float fields of all operators are columns of one (N, ·) array (``_FLOAT_LAYOUT``), so a
    round of frames gathers them in one call; ``rows[name]`` is each field's (N, ...) view.
    """

    def __init__(self, operators: Sequence[ScriptedOperator]) -> None:
        self.ops = list(operators)
        n = len(self.ops)
        self._f = np.zeros((n, _COL["amp_rad"].stop))
        self._b = np.zeros((n, _BCOL["engaged_belief"].stop), dtype=bool)
        self.rows = {name: self._field(name) for name, _, _ in BOUND_FIELDS}
        self.dt, self.gain, self.limit, self.amp_rad = (
            self._f[:, _COL[name].start] for name in ("dt", "gain", "limit", "amp_rad")
        )
        self._buttons: list[frozenset[str] | None] = [None] * n
        # The histories the visual correction looks up, as rows (a list trimmed on passing
        # HISTORY_LEN holds at most HISTORY_LEN + 1 entries): per operator the scenes' times
        # and hand positions (m) and the frames' times and plans (m), with their lengths.
        cap = HISTORY_LEN + 1
        self._hist = (
            np.zeros((n, cap)), np.zeros((n, cap, 2, 3)), np.zeros(n, dtype=np.int64),
            np.zeros((n, cap)), np.zeros((n, cap, 2, 3)), np.zeros(n, dtype=np.int64),
        )  # fmt: skip
        self._delay = np.zeros(n)

    def _field(self, name: str) -> np.ndarray:
        """The (N, ...) view of field ``name`` in the float or the bool rows."""
        for layout, cols, arr in ((_FLOAT_LAYOUT, _COL, self._f), (_BOOL_LAYOUT, _BCOL, self._b)):
            shape = dict(layout).get(name)
            if shape is not None:
                view = arr[:, cols[name]].reshape(len(self.ops), *shape)
                assert np.shares_memory(view, arr), name  # a view: the rows write through
                return view
        raise KeyError(name)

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
        self._delay[k] = op.delay
        st, sh, sn, pt, pv, pn = self._hist
        sn[k], pn[k] = len(op._history), len(op._plan_hist)
        st[k, : sn[k]] = op._history_t
        sh[k, : sn[k]] = [scene.hand_pos for scene in op._history]
        pt[k, : pn[k]] = op._plan_hist_t
        if pn[k]:
            pv[k, : pn[k]] = op._plan_hist

    def poll(
        self,
        slots: Sequence[int],
        t: Sequence[float],
        scenes: Sequence[SceneState],
        hand_pos: np.ndarray | None = None,
    ) -> PolledFrames:
        """``ScriptedOperator.poll`` of operators ``slots`` at control times ``t`` (per slot, s)
        seeing ``scenes`` (one per slot; ``hand_pos`` (M, 2, 3) m, if given, is their hand
        positions stacked); rows outside ``slots`` report no frame.

        Each operator's own ``observe_scene``, ``frame_due``, ``begin_frame`` and ``end_frame``,
        in the order its ``poll`` calls them (``test_vector_operators``)."""
        n, ops = len(self.ops), self.ops
        count = [0] * n
        events: list[list[str]] = [[] for _ in range(n)]
        due, t_due, scene_t = [], [], []
        for k, tk, scene in zip(slots, t, scenes, strict=True):
            op = ops[k]
            op.observe_scene(scene)
            scene_t.append(scene.t)
            if op.frame_due(tk):
                due.append(k)
                t_due.append(tk)
        if hand_pos is None:
            hand_pos = np.array([scene.hand_pos for scene in scenes]).reshape(-1, 2, 3)
        h = self._hist
        append_rows(h[0], h[1], h[2], np.asarray(slots, dtype=np.int64),
                    np.array(scene_t), hand_pos, HISTORY_LEN)  # fmt: skip
        while due:  # a round of frames: every operator with one due, then again
            later, t_later, t_frame = [], [], []
            for k, tk in zip(due, t_due, strict=True):
                op = ops[k]
                op.begin_frame()
                t_frame.append(op.t)
                count[k] += 1
                if op.pressed:
                    self._press(k, op.pressed, events[k])
                else:  # what _press does with nothing pressed: no edge
                    self._buttons[k] = _NO_BUTTONS
                op.end_frame()
                if op.frame_due(tk):
                    later.append(k)
                    t_later.append(tk)
            # The rest of the round's frames in one compiled call: record_plan, the visual
            # correction, the controller drive (the arithmetic of correct and drive_rows).
            # While bound, an operator's plan history is its rows of the batch's, not its list.
            frame_round(
                self._f, self._b, np.array(due), np.array(t_frame), self._delay, self._hist,
                HISTORY_LEN, _KERNEL_COLS,
            )  # fmt: skip
            due, t_due = later, t_later
        return self._newest(np.array(count, dtype=np.int64), events)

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
        out = PolledFrames(
            count, events, np.zeros(n), np.zeros((n, 2, 3)), np.zeros((n, 2, 4)),
            np.zeros((n, 2)), np.zeros((n, 2)),
        )  # fmt: skip
        has = count.nonzero()[0]
        if has.size:
            t = np.array([self.ops[k].t for k in has.tolist()])
            emit_rows(self._f, has, t, _KERNEL_COLS, (
                out.device_time, out.pos, out.quat, out.grip, out.trigger,
            ))  # fmt: skip
        return out


__all__ = [
    "BOUND_FIELDS",
    "DriveState",
    "OperatorBatch",
    "PolledFrames",
    "correct",
    "drive",
    "drive_rows",
    "emit",
]
