"""The batched environment's per-tick numerics as compiled (numba) calls over the rows.

Numpy over a leading axis of N = 32–64 episodes costs ~1–4 µs a call whatever N is, and a tick
made ~300 of them: the largest cost of a tick after the physics (``docs/design.md``, "Fourth
round"). Each kernel here is one call over all rows:

- :func:`frame_round`: a round of operator frames after their scripts (the plan history, the
  visual correction's two history look-ups and update, the controller drive), on the packed
  operator rows; :func:`append_rows` keeps the scene histories it looks up;
- :func:`emit_rows`: the newest frames' tremor and pose (numpy's ``np.sin`` between two calls);
- :func:`clutch_common`, :func:`gate_common`: the clutch mapping and the input gate of the
  common ticks (the quaternion offset stays numpy's matmul, the norms CPython's ``hypot``);
- :func:`tick_rate`, :func:`command_rows`, :func:`history_mean`: a tick's ramp rates and
  finger openings, the motor commands of any rows, the tick's mean torque;
- :func:`mat2quat`, :func:`quat2mat`: the readers' rotations.

Bit-exactness: every expression repeats its numpy or per-episode reference operation for
operation and in the same order (``((a + b) + c) + d`` sums, ``g · (p − s) · dt`` left to right,
``x · (lim / n)``), compiled without ``fastmath`` (no fused multiply-adds, no reassociation) and
with numpy's IEEE division, so the results are the reference's bits. Products by the signed
permutations ``R_ZUP_FROM_YUP`` and its quaternion form are summed over all their terms as a
matmul does; with 0 and ±1 coefficients such a sum has one value whatever its order. The tests
compare each kernel with its reference on random inputs (``tests/teleop_data/
test_vector_kernels.py``, ``test_vector_inputs.py``), and the env with ``G1TeleopEnv``.
"""

from __future__ import annotations

import functools

import numpy as np
from numba import njit

from teleop_data.transforms import _QUAT_ZUP_FROM_YUP, R_ZUP_FROM_YUP, hamilton

_jit = functools.partial(njit, cache=True, error_model="numpy")
"""Compiled once per signature, cached on disk; IEEE division (x / 0 is ±inf or NaN, as numpy's,
where numba's default would raise)."""

_R = np.ascontiguousarray(R_ZUP_FROM_YUP, dtype=np.float64)
_RT = np.ascontiguousarray(R_ZUP_FROM_YUP.T, dtype=np.float64)
_QT = np.ascontiguousarray(_QUAT_ZUP_FROM_YUP.T, dtype=np.float64)

# Indices into the ``cols`` argument of the operator kernels: the start column of each field in
# a packed float row (``operators._FLOAT_LAYOUT``); CORRECTING and ENGAGED index a packed bool row.
PLAN_POS, CORRECTION, SENT_POS, PLAN_QUAT, SENT_QUAT, CTRL_POS, CTRL_QUAT = range(7)
GRIP, DT, GAIN, LIMIT, CORRECTING, ENGAGED = range(7, 13)
TREMOR_F, TREMOR_A, TREMOR_PHASE, AMP_RAD, TRIGGER = range(13, 18)
N_COLS = 18


_quat_mul = _jit(inline="always")(hamilton)
"""``transforms.hamilton`` compiled: the product of one pair, its terms summed left to right."""


@_jit(inline="always")
def _rotate(v0, v1, v2, r):
    """``v @ r`` for one 3-vector, each output summed over i in index order."""
    o0 = (v0 * r[0, 0] + v1 * r[1, 0]) + v2 * r[2, 0]
    o1 = (v0 * r[0, 1] + v1 * r[1, 1]) + v2 * r[2, 1]
    o2 = (v0 * r[0, 2] + v1 * r[1, 2]) + v2 * r[2, 2]
    return o0, o1, o2


@_jit(inline="always")
def _bisect_right(a, n, x):
    """``bisect.bisect_right(a[:n], x)``: the first index whose entry is greater than x."""
    lo, hi = 0, n
    while lo < hi:
        mid = (lo + hi) // 2
        if x < a[mid]:
            hi = mid
        else:
            lo = mid + 1
    return lo


@_jit
def append_rows(times, values, length, rows, t, v, limit):
    """Append ``t`` (M,) s / ``v`` (M, 2, 3) to the histories of ``rows`` (M,) in ``times``
    (N, C) / ``values`` (N, C, 2, 3), ``length`` (N,) entries each; a history longer than
    ``limit`` then drops its oldest ``limit // 2``, as the operators' own lists do."""
    for i in range(rows.shape[0]):
        k = rows[i]
        n = length[k]
        times[k, n] = t[i]
        values[k, n] = v[i]
        length[k] = _trimmed(times, values, k, n + 1, limit)


@_jit(inline="always")
def _trimmed(times, values, k, n, limit):
    """Row k's history of n entries after the trim of a list longer than ``limit``."""
    if n <= limit:
        return n
    half = limit // 2
    for j in range(n - half):
        times[k, j] = times[k, j + half]
        values[k, j] = values[k, j + half]
    return n - half


@_jit
def _correct_rows(f, b, idx, t_frame, delay, hist, cols):
    """``operators.correct`` of the operators ``idx`` with a correcting arm, into their
    correction columns, from their histories ``hist`` = (scene times (N, C), scene hand
    positions (N, C, 2, 3), lengths (N,), plan times, plans, plan lengths): the scene seen one
    reaction delay before the frame, and the plan of the instant of that scene (the two
    look-ups of ``correction_inputs``)."""
    scene_t, scene_hand, scene_len, plan_t, plan, plan_len = hist
    c_corr, c_dt, c_gain, c_lim = cols[CORRECTION], cols[DT], cols[GAIN], cols[LIMIT]
    for i in range(idx.shape[0]):
        k = idx[i]
        act0 = b[k, cols[CORRECTING]] and b[k, cols[ENGAGED]]
        act1 = b[k, cols[CORRECTING] + 1] and b[k, cols[ENGAGED] + 1]
        if not (act0 or act1):
            continue
        si = max(_bisect_right(scene_t[k], scene_len[k], t_frame[i] - delay[k]) - 1, 0)
        pj = max(_bisect_right(plan_t[k], plan_len[k], scene_t[k, si]) - 1, 0)
        g, d, lim = f[k, c_gain], f[k, c_dt], f[k, c_lim]
        for a in range(2):
            if not (act0 if a == 0 else act1):
                continue
            c = c_corr + 3 * a
            p, s = plan[k, pj, a], scene_hand[k, si, a]
            n0 = f[k, c] + g * (p[0] - s[0]) * d
            n1 = f[k, c + 1] + g * (p[1] - s[1]) * d
            n2 = f[k, c + 2] + g * (p[2] - s[2]) * d
            n = np.sqrt((n0 * n0 + n1 * n1) + n2 * n2)
            if n > lim:
                s_ = lim / n
                n0, n1, n2 = n0 * s_, n1 * s_, n2 * s_
            f[k, c], f[k, c + 1], f[k, c + 2] = n0, n1, n2


@_jit
def _drive_rows(f, idx, cols, r):
    """``operators.drive_rows`` of the operators ``idx`` on their packed rows; returns the row
    of a controller quaternion that cannot be normalised, or -1."""
    for i in range(idx.shape[0]):
        k = idx[i]
        for a in range(2):
            pp, cr, sp = cols[PLAN_POS] + 3 * a, cols[CORRECTION] + 3 * a, cols[SENT_POS] + 3 * a
            pq, sq = cols[PLAN_QUAT] + 4 * a, cols[SENT_QUAT] + 4 * a
            w0 = f[k, pp] + f[k, cr]
            w1 = f[k, pp + 1] + f[k, cr + 1]
            w2 = f[k, pp + 2] + f[k, cr + 2]
            changed = w0 != f[k, sp] or w1 != f[k, sp + 1] or w2 != f[k, sp + 2]
            for e in range(4):
                changed = changed or f[k, pq + e] != f[k, sq + e]
            if not changed:
                continue
            if f[k, cols[GRIP] + a] > 0.5:
                cp, cq = cols[CTRL_POS] + 3 * a, cols[CTRL_QUAT] + 4 * a
                d0, d1, d2 = _rotate(w0 - f[k, sp], w1 - f[k, sp + 1], w2 - f[k, sp + 2], r)
                f[k, cp], f[k, cp + 1], f[k, cp + 2] = (
                    f[k, cp] + d0, f[k, cp + 1] + d1, f[k, cp + 2] + d2
                )  # fmt: skip
                q0, q1, q2, q3 = _quat_mul(
                    f[k, pq], f[k, pq + 1], f[k, pq + 2], f[k, pq + 3],
                    f[k, sq], -f[k, sq + 1], -f[k, sq + 2], -f[k, sq + 3],
                )  # fmt: skip
                x1, x2, x3 = _rotate(q1, q2, q3, r)
                o0, o1, o2, o3 = _quat_mul(
                    q0, x1, x2, x3, f[k, cq], f[k, cq + 1], f[k, cq + 2], f[k, cq + 3]
                )
                n = np.sqrt(((o0 * o0 + o1 * o1) + o2 * o2) + o3 * o3)
                if not np.isfinite(n) or n < 1e-12:
                    return k
                f[k, cq], f[k, cq + 1], f[k, cq + 2], f[k, cq + 3] = o0 / n, o1 / n, o2 / n, o3 / n
            f[k, sp], f[k, sp + 1], f[k, sp + 2] = w0, w1, w2
            for e in range(4):
                f[k, sq + e] = f[k, pq + e]
    return -1


@_jit
def _quat2mat_rows(q, out):
    for r in range(q.shape[0]):
        w, x, y, z = q[r, 0], q[r, 1], q[r, 2], q[r, 3]
        if w == 1.0 and x == 0.0 and y == 0.0 and z == 0.0:
            out[r] = 0.0
            out[r, 0, 0] = out[r, 1, 1] = out[r, 2, 2] = 1.0
            continue
        q00, q01, q02, q03 = w * w, w * x, w * y, w * z
        q11, q12, q13 = x * x, x * y, x * z
        q22, q23, q33 = y * y, y * z, z * z
        out[r, 0, 0] = ((q00 + q11) - q22) - q33
        out[r, 1, 1] = ((q00 - q11) + q22) - q33
        out[r, 2, 2] = ((q00 - q11) - q22) + q33
        out[r, 0, 1] = 2 * (q12 - q03)
        out[r, 0, 2] = 2 * (q13 + q02)
        out[r, 1, 0] = 2 * (q12 + q03)
        out[r, 1, 2] = 2 * (q23 - q01)
        out[r, 2, 0] = 2 * (q13 - q02)
        out[r, 2, 1] = 2 * (q23 + q01)


@_jit
def _mat2quat_rows(m, out):
    for r in range(m.shape[0]):
        m0, m1, m2 = m[r, 0, 0], m[r, 0, 1], m[r, 0, 2]
        m3, m4, m5 = m[r, 1, 0], m[r, 1, 1], m[r, 1, 2]
        m6, m7, m8 = m[r, 2, 0], m[r, 2, 1], m[r, 2, 2]
        tr = (m0 + m4) + m8
        if tr > 0:
            s = 0.5 * np.sqrt(1 + tr)
            q0, q1, q2, q3 = s, 0.25 * (m7 - m5) / s, 0.25 * (m2 - m6) / s, 0.25 * (m3 - m1) / s
        elif m0 > m4 and m0 > m8:
            s = 0.5 * np.sqrt(((1 + m0) - m4) - m8)
            q0, q1, q2, q3 = 0.25 * (m7 - m5) / s, s, 0.25 * (m1 + m3) / s, 0.25 * (m2 + m6) / s
        elif m4 > m8:
            s = 0.5 * np.sqrt(((1 - m0) + m4) - m8)
            q0, q1, q2, q3 = 0.25 * (m2 - m6) / s, 0.25 * (m1 + m3) / s, s, 0.25 * (m5 + m7) / s
        else:
            s = 0.5 * np.sqrt(((1 - m0) - m4) + m8)
            q0, q1, q2, q3 = 0.25 * (m3 - m1) / s, 0.25 * (m2 + m6) / s, 0.25 * (m5 + m7) / s, s
        n = np.sqrt(((q0 * q0 + q1 * q1) + q2 * q2) + q3 * q3)
        out[r, 0], out[r, 1], out[r, 2], out[r, 3] = q0 / n, q1 / n, q2 / n, q3 / n


def quat2mat(q: np.ndarray) -> np.ndarray:
    """:func:`teleop_data.transforms.quat2mat_batch` compiled: (..., 4) wxyz unit quaternions →
    (..., 3, 3) rotation matrices, the same bits."""
    flat = np.ascontiguousarray(q, dtype=np.float64).reshape(-1, 4)
    out = np.empty((flat.shape[0], 3, 3))
    _quat2mat_rows(flat, out)
    return out.reshape(*q.shape[:-1], 3, 3)


def mat2quat(m: np.ndarray) -> np.ndarray:
    """:func:`teleop_data.transforms.mat2quat_batch` compiled: (..., 3, 3) rotation matrices →
    (..., 4) unit wxyz quaternions, the same bits (every branch)."""
    flat = np.ascontiguousarray(m, dtype=np.float64).reshape(-1, 3, 3)
    out = np.empty((flat.shape[0], 4))
    _mat2quat_rows(flat, out)
    return out.reshape(*m.shape[:-2], 4)


@_jit
def _tremor_phases(f, has, t, cols):
    """``emit``'s sine arguments: (2, M, 2, 3), the tremor phases ``2π f t + φ`` and the
    rotational ones ``0.9 · phase`` with the axes reversed."""
    out = np.empty((2, has.shape[0], 2, 3))
    two_pi = 2 * np.pi
    for m in range(has.shape[0]):
        k = has[m]
        for a in range(2):
            for i in range(3):
                c = 3 * a + i
                out[0, m, a, i] = (
                    two_pi * f[k, cols[TREMOR_F] + c] * t[m] + f[k, cols[TREMOR_PHASE] + c]
                )
        for a in range(2):
            for i in range(3):
                out[1, m, a, i] = 0.9 * out[0, m, a, 2 - i]
    return out


@_jit
def _emit_rows(f, has, t, sines, cols, time, pos, quat, grip, trigger):
    """The rest of ``emit`` from the sines of :func:`_tremor_phases`, into rows ``has`` of the
    polled frames' arrays (device time, WebXR pose, grip, trigger)."""
    for m in range(has.shape[0]):
        k = has[m]
        time[k] = t[m]
        half_amp = 0.5 * f[k, cols[AMP_RAD]]
        for a in range(2):
            for i in range(3):
                c = 3 * a + i
                trem = f[k, cols[TREMOR_A] + c] * sines[0, m, a, i]
                pos[k, a, i] = f[k, cols[CTRL_POS] + c] + trem
            hx = half_amp * sines[1, m, a, 0]
            hy = half_amp * sines[1, m, a, 1]
            hz = half_amp * sines[1, m, a, 2]
            n = np.sqrt(((1.0 + hx * hx) + hy * hy) + hz * hz)
            cq = cols[CTRL_QUAT] + 4 * a
            w, x, y, z = _quat_mul(
                1.0 / n, hx / n, hy / n, hz / n, f[k, cq], f[k, cq + 1], f[k, cq + 2], f[k, cq + 3]
            )
            quat[k, a, 0], quat[k, a, 1], quat[k, a, 2], quat[k, a, 3] = w, x, y, z
            grip[k, a] = f[k, cols[GRIP] + a]
            trigger[k, a] = f[k, cols[TRIGGER] + a]


def emit_rows(
    f: np.ndarray, has: np.ndarray, t: np.ndarray, cols: np.ndarray, out: tuple[np.ndarray, ...]
) -> None:
    """:func:`~teleop_data.vector.operators.emit` of the operators in rows ``has`` (M,) at
    device times ``t`` (M,) s, written into rows ``has`` of ``out`` = (device time (N,), WebXR
    position (N, 2, 3) m, quaternion (N, 2, 4), grip, trigger (N, 2)). The sines stay numpy's
    ``np.sin`` (one call on the stacked arguments, elementwise as emit's two calls)."""
    sines = np.sin(_tremor_phases(f, has, t, cols))
    _emit_rows(f, has, t, sines, cols, *out)


# ----------------------------------------------------------------------------- physics
@_jit
def tick_rate(q_target, prev, grippers, dt, open_m, fingers, ctrl):
    """A control tick's ramp rate ``(q_target − prev) / dt`` (n, 14) rad/s, returned, and its
    finger openings ``open_m · (1 − clip(grip, 0, 1))`` (m) into ``ctrl`` at the finger
    actuators ``fingers`` (2, 2), for every row."""
    n, nj = q_target.shape
    rate = np.empty((n, nj))
    for r in range(n):
        for j in range(nj):
            rate[r, j] = (q_target[r, j] - prev[r, j]) / dt
        for a in range(2):
            g = grippers[r, a]
            if g < 0.0:
                g = 0.0
            if g > 1.0:
                g = 1.0
            opening = open_m * (1.0 - g)
            ctrl[r, fingers[a, 0]] = opening
            ctrl[r, fingers[a, 1]] = opening
    return rate


@_jit
def command_rows(rows, prev, rate, tau, kd, ix, act, ctrl, cur_tau, cur_rate):
    """``BatchScene._write_command`` of ``rows`` (M,): the PD integrators start at ``prev``
    (M, 14) rad and ramp at ``rate`` (rad/s), the feed-forward motors get ``τ_ff + Kd · rate``
    (N·m); ``ix`` = (PD act slots, PD actuators, feed-forward actuators), (14,) each."""
    act_state, act_pd, act_ff = ix
    for i in range(rows.shape[0]):
        r = rows[i]
        for j in range(prev.shape[1]):
            act[r, act_state[j]] = prev[i, j]
            ctrl[r, act_pd[j]] = rate[i, j]
            ctrl[r, act_ff[j]] = tau[i, j] + kd[r, j] * rate[i, j]
            cur_tau[r, j] = tau[i, j]
            cur_rate[r, j] = rate[i, j]


@_jit
def history_mean(history, columns):
    """The mean over a tick's substeps of sensor histories: ``history`` (n, nhistory) rows,
    ``columns`` (nsample, d) the value slots oldest first; (n, d), summed from 0 in substep
    order and divided by nsample, as ``TeleopSim`` averages its substeps' torques."""
    n, (ns, d) = history.shape[0], columns.shape
    out = np.zeros((n, d))
    for r in range(n):
        for s in range(ns):
            for j in range(d):
                out[r, j] += history[r, columns[s, j]]
        for j in range(d):
            out[r, j] /= ns
    return out


# ----------------------------------------------------------------------------- inputs
@_jit
def _clutch_front(rows, pos, quat, grip, engaged, locked, pos_offset, quat_offset, engage,
                  release, scale, rt, qt):  # fmt: skip
    """Which arms stay engaged and which stay released (``stay``, ``idle`` (M, 2)), and the
    clutch mapping up to its one general product for those that stay engaged: ``robot_frame``
    of their WebXR poses (the signed-permutation products summed in index order, so exactly
    numpy's), their position targets and quaternion offsets gathered. Returns (stay, idle,
    pairs (K, 3): slot position i, arm a, row k; q (K, 4); target positions (K, 3); finite
    (K,) bool; offsets (K, 4, 4))."""
    m = rows.shape[0]
    pairs = np.empty((2 * m, 3), dtype=np.int64)
    stay = np.zeros((m, 2), dtype=np.bool_)
    idle = np.zeros((m, 2), dtype=np.bool_)
    kq = 0
    for i in range(m):
        for a in range(2):
            g = grip[i, a] if np.isfinite(grip[i, a]) else 0.0
            eng = engaged[rows[i], a]
            stay[i, a] = eng and g > release
            idle[i, a] = not eng and not locked[rows[i], a] and g < engage
            if stay[i, a]:
                pairs[kq, 0], pairs[kq, 1], pairs[kq, 2] = i, a, rows[i]
                kq += 1
    pairs = pairs[:kq]
    q = np.empty((kq, 4))
    tp = np.empty((kq, 3))
    good = np.empty(kq, dtype=np.bool_)
    offsets = np.empty((kq, 4, 4))
    for j in range(kq):
        i, a, k = pairs[j, 0], pairs[j, 1], pairs[j, 2]
        for c in range(3):
            p = (pos[i, a, 0] * rt[0, c] + pos[i, a, 1] * rt[1, c]) + pos[i, a, 2] * rt[2, c]
            tp[j, c] = pos_offset[k, a, c] + (p if scale == 1.0 else scale * p)
        w, x, y, z = quat[i, a, 0], quat[i, a, 1], quat[i, a, 2], quat[i, a, 3]
        n = np.sqrt(((w * w + x * x) + y * y) + z * z)
        unit = n > 1e-12 and n < np.inf
        sc = 1.0 / n if w >= 0 else -1.0 / n
        for c in range(4):
            v = ((w * qt[0, c] + x * qt[1, c]) + y * qt[2, c]) + z * qt[3, c]
            q[j, c] = v * sc if unit else np.nan
        good[j] = np.isfinite((tp[j, 0] + tp[j, 1]) + tp[j, 2]) and not np.isnan(q[j, 0])
        offsets[j] = quat_offset[k, a]
    return stay, idle, pairs, q, tp, good, offsets


@_jit
def _clutch_back(rows, stay, idle, pairs, tq, tp, good, trigger, state):
    """The rest of ``ClutchBatch.update``'s common ticks: the short-way sign of the mapped
    orientations, the new targets of the arms that stay engaged and map to finite ones, the
    held targets of the idle arms and the grippers; returns ok | idle (M, 2): the arms done."""
    s_pos, s_quat, out_pos, out_quat, gripper = state
    m = rows.shape[0]
    done = np.zeros((m, 2), dtype=np.bool_)
    for j in range(pairs.shape[0]):
        if not good[j]:
            continue
        i, a, k = pairs[j, 0], pairs[j, 1], pairs[j, 2]
        last = s_quat[k, a]
        d = (tq[j, 0] * last[0] + tq[j, 1] * last[1]) + tq[j, 2] * last[2]
        d = d + tq[j, 3] * last[3]
        for c in range(4):
            v = -tq[j, c] if d < 0.0 else tq[j, c]
            s_quat[k, a, c] = v
            out_quat[k, a, c] = v
        for c in range(3):
            s_pos[k, a, c] = tp[j, c]
            out_pos[k, a, c] = tp[j, c]
        done[i, a] = True
    for i in range(m):
        k = rows[i]
        for a in range(2):
            if stay[i, a] or idle[i, a]:
                t = trigger[i, a]
                if np.isfinite(t):
                    gripper[k, a] = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
            if idle[i, a]:
                for c in range(3):
                    out_pos[k, a, c] = s_pos[k, a, c]
                for c in range(4):
                    out_quat[k, a, c] = s_quat[k, a, c]
                done[i, a] = True
    return done


def clutch_common(
    rows: np.ndarray,
    frame: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    state: tuple[np.ndarray, ...],
    engage: float,
    release: float,
    scale: float,
) -> np.ndarray:
    """``ClutchBatch.update``'s common ticks of slots ``rows`` (M,) with frames ``frame`` =
    (WebXR positions (M, 2, 3) m, orientations (M, 2, 4), grip, trigger (M, 2)) on the clutch
    rows ``state`` = (held positions, quaternions, target positions, quaternions, engaged,
    locked, gripper, position offsets, quaternion offsets), in place. The quaternion offsets
    apply in numpy's matmul, the call the per-slot clutch makes. Returns (M, 2) bool: the arms
    done (the rest go the per-arm way)."""
    pos, quat, grip, trigger = frame
    s_pos, s_quat, out_pos, out_quat, engaged, locked, gripper, pos_off, quat_off = state
    stay, idle, pairs, q, tp, good, offsets = _clutch_front(
        rows, pos, quat, grip, engaged, locked, pos_off, quat_off, engage, release, scale, _RT,
        _QT,
    )  # fmt: skip
    tq = np.matmul(offsets, q[:, :, None])[:, :, 0]
    return _clutch_back(
        rows, stay, idle, pairs, tq, tp, good, trigger, (s_pos, s_quat, out_pos, out_quat, gripper)
    )


@_jit
def gate_common(rows, t, ft, pos, quat, n, jump, state, limits):
    """``InputGateBatch.check`` after its two norms (``n`` (M, 2) of the quaternions, ``jump``
    (M, 2) m from the last targets, ``math.hypot``'s): the clock and per-arm checks of slots
    ``rows`` at control times ``t`` (M,) s, device times ``ft`` (M,) s; where every check
    passes, the new targets and clocks into ``state`` = (targets (N, 2, 3) m, quaternions
    (N, 2, 4), frame times (N,) s, fresh times (N,) s, stale-holds flags (N,)). ``limits`` =
    (stale s, quaternion norm tolerance, max jump m, min dot, workspace lo (3,), hi (3,)).
    Returns (M,) bool: the slots that passed (the rest go through their own layer)."""
    s_pos, s_quat, s_ft, s_fresh, stale = state
    stale_s, qtol, max_jump, min_dot, lo, hi = limits
    m = rows.shape[0]
    common = np.zeros(m, dtype=np.bool_)
    for i in range(m):
        k = rows[i]
        last_ft = s_ft[k]
        ok = np.isfinite(ft[i]) and np.isfinite(t[i]) and not ft[i] < last_ft
        fresh = t[i] if (np.isnan(last_ft) or ft[i] > last_ft) else s_fresh[k]
        ok = ok and not t[i] - fresh > stale_s
        qn = np.empty((2, 4))
        for a in range(2):
            if not ok:
                break
            for c in range(4):
                qn[a, c] = quat[i, a, c] / n[i, a]
            last = s_quat[k, a]
            dot = (qn[a, 0] * last[0] + qn[a, 1] * last[1]) + qn[a, 2] * last[2]
            dot = abs(dot + qn[a, 3] * last[3])
            fin = True
            inside = True
            for c in range(3):
                fin = fin and np.isfinite(pos[i, a, c])
                inside = inside and pos[i, a, c] >= lo[c] and pos[i, a, c] <= hi[c]
            for c in range(4):
                fin = fin and np.isfinite(quat[i, a, c])
            ok = fin and abs(n[i, a] - 1.0) <= qtol and jump[i, a] <= max_jump
            ok = ok and dot >= min_dot and inside
        if not ok:
            continue
        common[i] = True
        s_pos[k] = pos[i]
        s_quat[k] = qn
        s_fresh[k] = fresh
        s_ft[k] = ft[i]
        stale[k] = True
    return common


def frame_round(
    f: np.ndarray,
    b: np.ndarray,
    idx: np.ndarray,
    t_frame: np.ndarray,
    delay: np.ndarray,
    hist: tuple[np.ndarray, ...],
    limit: int,
    cols: np.ndarray,
) -> None:
    """One round of frames of the operators in rows ``idx`` (M,), after their scripts, in
    place: the plans into their histories (``record_plan``), the visual correction, the
    controller drive, on the packed float rows ``f`` (N, F) and bool rows ``b`` (N, B).

    ``t_frame`` (M,) s: the frames' times; ``delay`` (N,) s: each operator's reaction delay;
    ``hist``: the histories (see :func:`_correct_rows`), lists of at most ``limit`` entries
    once trimmed; ``cols``: column starts (the module's indices). Raises ValueError, as the
    numpy path does, for a controller quaternion that cannot be normalised (the rows before
    it in the round are then already written).
    """
    c = cols[PLAN_POS]
    append_rows(*hist[3:], idx, t_frame, f[idx, c : c + 6].reshape(-1, 2, 3), limit)
    _correct_rows(f, b, idx, t_frame, delay, hist, cols)
    bad = _drive_rows(f, idx, cols, _R)
    if bad >= 0:
        raise ValueError(f"cannot normalise the controller quaternion of operator row {bad}")


__all__ = [
    "N_COLS",
    "append_rows",
    "clutch_common",
    "emit_rows",
    "frame_round",
    "gate_common",
    "history_mean",
    "mat2quat",
    "command_rows",
    "quat2mat",
    "tick_rate",
]
