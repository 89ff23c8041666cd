"""Resampling recorded streams onto a fixed dataset grid (docs/design.md § Conversion).

Times are int64 nanoseconds. The grid of a piece starts at its first tick and steps by
``1e9 / fps`` ns; the dataset fps divides the control rate, so every grid point is a control tick
time. Policies (each vectorised over the grid):

- :func:`lerp_at`: joint values and positions. At a sample time the sample itself is returned
  (bit-exact); between two samples, linear interpolation.
- :func:`slerp_at`: unit quaternions (wxyz), spherical interpolation on the short arc (the sign
  check), the sample itself at a sample time.
- :func:`last_at_or_before`: commands and discrete flags, the newest sample at or before t.
- :func:`any_within`: button presses, true if any sample in [t, t + period) is.

Each stream has a maximum age: :func:`split_on_gaps` cuts a stream where two consecutive samples
are further apart than that, so the policies above never bridge a longer gap; the caller decides
what to do with the pieces (convert them separately, or drop the short ones) and says so.
"""

from __future__ import annotations

import numpy as np

NS_PER_S = 1_000_000_000


def period_ns(fps: int) -> int:
    """Grid period in ns for ``fps`` (which must divide 1e9 exactly)."""
    if fps <= 0 or NS_PER_S % fps:
        raise ValueError(f"fps must be a positive divisor of 1e9, got {fps!r}")
    return NS_PER_S // fps


def grid(start_ns: int, end_ns: int, step_ns: int) -> np.ndarray:
    """Grid points ``start + i·step`` in [start, end) as int64 ns (⌈(end − start)/step⌉ points)."""
    if step_ns <= 0:
        raise ValueError(f"grid step must be > 0 ns, got {step_ns}")
    n = max(0, -(-(int(end_ns) - int(start_ns)) // int(step_ns)))
    return int(start_ns) + np.arange(n, dtype=np.int64) * int(step_ns)


def split_on_gaps(t_ns: np.ndarray, max_gap_ns: int) -> list[tuple[int, int]]:
    """Index ranges ``[i0, i1)`` of ``t_ns`` (sorted) inside which consecutive samples are at most
    ``max_gap_ns`` apart."""
    t = np.asarray(t_ns, dtype=np.int64)
    if t.size == 0:
        return []
    cuts = np.flatnonzero(np.diff(t) > max_gap_ns) + 1
    bounds = [0, *cuts.tolist(), int(t.size)]
    return list(zip(bounds[:-1], bounds[1:], strict=True))


def _bracket(t_src: np.ndarray, t_grid: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each grid time: index i of the newest sample at or before it, index j = i + 1
    (clipped), and the weight w in [0, 1) of sample j. Raises ValueError outside the samples."""
    t_src = np.asarray(t_src, dtype=np.int64)
    t_grid = np.asarray(t_grid, dtype=np.int64)
    if t_src.size == 0:
        raise ValueError("no samples to resample")
    if t_grid.size and (t_grid[0] < t_src[0] or t_grid[-1] > t_src[-1]):
        raise ValueError(
            f"grid [{t_grid[0]}, {t_grid[-1]}] ns reaches outside the samples "
            f"[{t_src[0]}, {t_src[-1]}] ns"
        )
    i = np.searchsorted(t_src, t_grid, side="right") - 1
    j = np.minimum(i + 1, t_src.size - 1)
    span = (t_src[j] - t_src[i]).astype(float)
    w = np.where(span > 0, (t_grid - t_src[i]) / np.where(span > 0, span, 1.0), 0.0)
    return i, j, w


def max_age_ns(t_src: np.ndarray, t_grid: np.ndarray) -> np.ndarray:
    """Age (ns) of the newest sample at or before each grid time."""
    i, _, _ = _bracket(t_src, t_grid)
    return np.asarray(t_grid, dtype=np.int64) - np.asarray(t_src, dtype=np.int64)[i]


def lerp_at(t_src: np.ndarray, x: np.ndarray, t_grid: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``x`` (n, …) sampled at ``t_src`` onto ``t_grid``; a grid time
    equal to a sample time returns that sample unchanged."""
    x = np.asarray(x)
    i, j, w = _bracket(t_src, t_grid)
    exact = w == 0.0
    wb = w.reshape(-1, *([1] * (x.ndim - 1)))
    mixed = x[i] + wb * (x[j] - x[i])
    return np.where(exact.reshape(wb.shape), x[i], mixed)


def slerp_pairs(a: np.ndarray, b: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Slerp between unit quaternions ``a`` and ``b`` (…, 4, wxyz) with weights ``w`` (…) on the
    short arc (``b`` is negated where ``a·b < 0``). Nearly equal pairs fall back to normalised
    lerp; pairs with a zero quaternion (an absent object) are linearly interpolated."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    w = np.asarray(w, dtype=float)[..., None]
    d = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(d < 0, -b, b)
    d = np.abs(d)
    na = np.linalg.norm(a, axis=-1, keepdims=True)
    nb = np.linalg.norm(b, axis=-1, keepdims=True)
    valid = (na > 0.5) & (nb > 0.5)
    cos = np.clip(d / np.where(valid, na * nb, 1.0), -1.0, 1.0)
    th = np.arccos(cos)
    s = np.sin(th)
    near = s < 1e-6
    safe_s = np.where(near, 1.0, s)
    ca = np.where(near, 1.0 - w, np.sin((1.0 - w) * th) / safe_s)
    cb = np.where(near, w, np.sin(w * th) / safe_s)
    q = ca * a + cb * b
    nq = np.linalg.norm(q, axis=-1, keepdims=True)
    q = np.where(valid & near, q / np.where(nq > 0, nq, 1.0), q)
    lerp = a + w * (b - a)
    return np.where(valid, q, lerp)


def slerp_at(t_src: np.ndarray, quat: np.ndarray, t_grid: np.ndarray) -> np.ndarray:
    """Quaternions ``quat`` (n, …, 4, wxyz) sampled at ``t_src`` slerped onto ``t_grid``; a grid
    time equal to a sample time returns that sample unchanged (also its sign)."""
    quat = np.asarray(quat, dtype=float)
    i, j, w = _bracket(t_src, t_grid)
    wb = w.reshape(-1, *([1] * (quat.ndim - 2)))
    mixed = slerp_pairs(quat[i], quat[j], np.broadcast_to(wb, quat[i].shape[:-1]))
    exact = (w == 0.0).reshape(-1, *([1] * (quat.ndim - 1)))
    return np.where(exact, quat[i], mixed)


def last_at_or_before(
    t_src: np.ndarray, x: np.ndarray, t_grid: np.ndarray, max_age: int | None = None
) -> np.ndarray:
    """The newest sample of ``x`` at or before each grid time. With ``max_age`` (ns), raises
    ValueError if any grid time's newest sample is older."""
    i, _, _ = _bracket(t_src, t_grid)
    if max_age is not None:
        age = np.asarray(t_grid, dtype=np.int64) - np.asarray(t_src, dtype=np.int64)[i]
        if age.size and int(age.max()) > max_age:
            k = int(np.argmax(age))
            raise ValueError(
                f"newest sample at grid time {int(t_grid[k])} ns is {int(age[k])} ns old "
                f"(maximum age {max_age} ns)"
            )
    return np.asarray(x)[i]


def any_within(
    t_src: np.ndarray, flags: np.ndarray, t_grid: np.ndarray, step_ns: int
) -> np.ndarray:
    """For each grid frame [t, t + step): True where any sample inside it is True (per column
    of ``flags`` (n, …) bool). Frames without samples are False."""
    t_src = np.asarray(t_src, dtype=np.int64)
    flags = np.asarray(flags, dtype=bool)
    t_grid = np.asarray(t_grid, dtype=np.int64)
    lo = np.searchsorted(t_src, t_grid, side="left")
    hi = np.searchsorted(t_src, t_grid + step_ns, side="left")
    counts = np.concatenate(
        [np.zeros((1, *flags.shape[1:]), dtype=np.int64), np.cumsum(flags, axis=0)]
    )
    return (counts[hi] - counts[lo]) > 0
