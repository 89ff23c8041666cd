"""Episode metrics from the true simulator state, and their aggregation over episodes.

Everything here reads the *true* sim state (joint positions and velocities straight from
``MjData``, the torque the motors actually applied), never the noisy encoder readings a
controller sees: differentiating ±0.01 rad of encoder noise at 50 Hz alone gives ~35 rad/s² of
fake acceleration (docs/design.md § PPO).

Per episode (:func:`episode_metrics`), from an :class:`EpisodeTrace` of N control ticks:

- ``tracking_error_cm`` / ``tracking_error_p95_cm``: mean and 95th percentile of
  ``|target_pos − hand_pos|`` over the engaged (hand, tick) samples, cm.
- ``orientation_error_deg``: mean geodesic angle between commanded and true palm orientation over
  the same samples, degrees.
- ``smoothness_rad_s2``: mean |q̈| over ticks and joints, q̈ = Δq̇ / dt at the control rate.
- ``jerk``: RMS over ticks and joints of Δ²q̇ / dt², rad/s³.
- ``torque_nm``: mean |τ| over ticks and joints, N·m. ``energy_j``: Σ |τ·q̇| dt, J.
- ``success`` (1.0 / 0.0) and ``duration_s`` (N·dt).

Over episodes (:func:`aggregate`): mean and a 95 % interval per metric (Student t on the mean;
Wilson score for the success rate), NaN episodes left out and counted. :func:`paired_difference`
compares two controllers run on the same seeds.

The Student t quantile is computed here (no SciPy in the project's own dependencies): the t
distribution's tail is a regularised incomplete beta function, evaluated by its continued
fraction, and inverted by bisection. It is accurate to ~1e-10 for any df ≥ 1 (checked against
SciPy's ``t.ppf`` in the tests when SciPy happens to be importable).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np

Array = np.ndarray

CONTROL_DT: float = 0.02
"""Teleop / policy control period, s (50 Hz)."""
N_ARM_JOINTS: int = 14
"""Both G1 arms, 7 joints each, in the actuated order (left arm first)."""
N_HANDS: int = 2
"""Hand index 0 is the left hand, 1 the right."""

_Z95: float = NormalDist().inv_cdf(0.975)  # 1.959963984540054

# Per-episode keys and the names aggregate() reports them under.
_AGGREGATE_NAMES: dict[str, str] = {
    "success": "success_rate",
    "tracking_error_cm": "tracking_error_cm",
    "orientation_error_deg": "orientation_error_deg",
    "smoothness_rad_s2": "smoothness_rad_s2",
    "jerk": "jerk",
    "torque_nm": "torque_nm",
    "energy_j": "energy",
    "duration_s": "duration_s",
}


# --------------------------------------------------------------------------------------------
# Episode trace
# --------------------------------------------------------------------------------------------


# Per-tick shape of every array field of EpisodeTrace (the first axis, N ticks, is left out).
_FIELD_SHAPES: dict[str, tuple[int, ...]] = {
    "q": (N_ARM_JOINTS,),
    "qd": (N_ARM_JOINTS,),
    "tau": (N_ARM_JOINTS,),
    "target_pos": (N_HANDS, 3),
    "target_quat": (N_HANDS, 4),
    "hand_pos": (N_HANDS, 3),
    "hand_quat": (N_HANDS, 4),
    "engaged": (N_HANDS,),
}


def _shape_str(shape: tuple[int | str, ...]) -> str:
    """``(N, 14)``-style text of a shape, like ``str(tuple)`` but without quotes around ``N``."""
    inner = ", ".join(str(s) for s in shape)
    return f"({inner},)" if len(shape) == 1 else f"({inner})"


@dataclass
class EpisodeTrace:
    """Per-control-tick record of one episode, from the true sim state.

    N is the number of control ticks (N ≥ 0); arrays are converted to numpy on construction
    (floats as float64, ``engaged`` as bool) and their shapes checked.

    Attributes:
        dt: control period, s (0.02 at 50 Hz).
        q: (N, 14) arm joint positions, rad.
        qd: (N, 14) true arm joint velocities, rad/s.
        tau: (N, 14) torque actually applied by the motors, mean over the tick's substeps, N·m.
        target_pos: (N, 2, 3) commanded palm positions (through the clutch), m; hand 0 is left.
        target_quat: (N, 2, 4) commanded palm orientations, wxyz.
        hand_pos: (N, 2, 3) true palm positions, m.
        hand_quat: (N, 2, 4) true palm orientations, wxyz.
        engaged: (N, 2) whether each hand's clutch was engaged at that tick.
        success: whether the task's success detector fired.
    """

    dt: float
    q: Array
    qd: Array
    tau: Array
    target_pos: Array
    target_quat: Array
    hand_pos: Array
    hand_quat: Array
    engaged: Array
    success: bool

    def __post_init__(self) -> None:
        self.dt = float(self.dt)
        if not (math.isfinite(self.dt) and self.dt > 0.0):
            raise ValueError(
                f"EpisodeTrace.dt must be a positive finite period in s, got {self.dt}"
            )
        self.success = bool(self.success)
        n: int | None = None
        for name, tail in _FIELD_SHAPES.items():
            dtype = bool if name == "engaged" else float
            arr = np.asarray(getattr(self, name), dtype=dtype)
            if n is None and arr.ndim >= 1:
                n = arr.shape[0]
            expected = (n if n is not None else "N", *tail)
            if arr.ndim != len(expected) or arr.shape[1:] != tail or arr.shape[0] != n:
                raise ValueError(
                    f"EpisodeTrace.{name}: expected shape {_shape_str(expected)}, "
                    f"got {_shape_str(arr.shape)}"
                )
            setattr(self, name, arr)

    @property
    def n_ticks(self) -> int:
        """Number of control ticks N."""
        return int(self.q.shape[0])


class TraceRecorder:
    """Accumulates one :class:`EpisodeTrace` tick by tick, into preallocated, growing buffers.

    Usage: ``rec = TraceRecorder(dt)``; once per control tick ``rec.append(...)``; at the end
    ``trace = rec.finish(success)``. Buffers double when full, so appending is amortised O(1) and
    allocation-free in the steady state.
    """

    def __init__(self, dt: float = CONTROL_DT, capacity: int = 1024) -> None:
        """``dt``: control period, s. ``capacity``: initial number of ticks to preallocate."""
        self.dt = float(dt)
        self._n = 0
        cap = max(1, int(capacity))
        self._buf: dict[str, Array] = {
            name: np.zeros((cap, *tail), dtype=bool if name == "engaged" else float)
            for name, tail in _FIELD_SHAPES.items()
        }

    def __len__(self) -> int:
        return self._n

    def append(
        self,
        q: Array,
        qd: Array,
        tau: Array,
        target_pos: Array,
        target_quat: Array,
        hand_pos: Array,
        hand_quat: Array,
        engaged: Array,
    ) -> None:
        """Record one control tick; shapes as one row of :class:`EpisodeTrace`'s fields.

        ``q``, ``qd``, ``tau``: (14,) rad, rad/s, N·m; ``target_pos``, ``hand_pos``: (2, 3) m;
        ``target_quat``, ``hand_quat``: (2, 4) wxyz; ``engaged``: (2,) bool. Values are copied.
        """
        values = {
            "q": q,
            "qd": qd,
            "tau": tau,
            "target_pos": target_pos,
            "target_quat": target_quat,
            "hand_pos": hand_pos,
            "hand_quat": hand_quat,
            "engaged": engaged,
        }
        # Validate everything before writing anything, so a bad call leaves the recorder intact.
        rows = {}
        for name, tail in _FIELD_SHAPES.items():
            row = np.asarray(values[name])
            if row.shape != tail:
                raise ValueError(
                    f"TraceRecorder.append: {name} expected shape {_shape_str(tail)}, "
                    f"got {_shape_str(row.shape)}"
                )
            rows[name] = row
        if self._n == next(iter(self._buf.values())).shape[0]:
            self._grow()
        for name, row in rows.items():
            self._buf[name][self._n] = row
        self._n += 1

    def _grow(self) -> None:
        for name, buf in self._buf.items():
            new = np.zeros((2 * buf.shape[0], *buf.shape[1:]), dtype=buf.dtype)
            new[: self._n] = buf[: self._n]
            self._buf[name] = new

    def finish(self, success: bool) -> EpisodeTrace:
        """The recorded episode as an :class:`EpisodeTrace` (arrays copied, trimmed to N)."""
        arrays = {name: buf[: self._n].copy() for name, buf in self._buf.items()}
        return EpisodeTrace(dt=self.dt, success=success, **arrays)


# --------------------------------------------------------------------------------------------
# Per-episode metrics
# --------------------------------------------------------------------------------------------


def quat_angle_batch(a: Array, b: Array) -> Array:
    """Geodesic angle between unit wxyz quaternions, rad in [0, π], shape ``a.shape[:-1]``.

    Vectorised :func:`teleop_data.transforms.quat_angle`, but computed as
    ``2·atan2(|vec(a* ⊗ b)|, |w(a* ⊗ b)|)``, which stays accurate for small angles (the
    ``arccos`` form loses half the digits there). Inputs are normalised first.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    aw, av = a[..., 0], a[..., 1:]
    bw, bv = b[..., 0], b[..., 1:]
    # conj(a) ⊗ b = (aw bw + av·bv, aw bv − bw av − av × bv)
    w = aw * bw + np.sum(av * bv, axis=-1)
    v = aw[..., None] * bv - bw[..., None] * av - np.cross(av, bv)
    return 2.0 * np.arctan2(np.linalg.norm(v, axis=-1), np.abs(w))


def episode_metrics(trace: EpisodeTrace) -> dict[str, float]:
    """Metrics of one episode; see the module docstring for definitions and units.

    Returns plain floats under the keys ``tracking_error_cm``, ``tracking_error_p95_cm``,
    ``orientation_error_deg`` (NaN when no hand is ever engaged), ``smoothness_rad_s2``
    (NaN for N < 2), ``jerk`` (NaN for N < 3), ``torque_nm``, ``energy_j``, ``success``,
    ``duration_s``.
    """
    dt = trace.dt
    n = trace.n_ticks
    nan = float("nan")

    engaged = trace.engaged
    if engaged.any():
        pos_err_cm = 100.0 * np.linalg.norm(trace.target_pos - trace.hand_pos, axis=-1)[engaged]
        ang_err_deg = np.degrees(quat_angle_batch(trace.target_quat, trace.hand_quat)[engaged])
        tracking = float(np.mean(pos_err_cm))
        tracking_p95 = float(np.percentile(pos_err_cm, 95.0))
        orientation = float(np.mean(ang_err_deg))
    else:
        tracking = tracking_p95 = orientation = nan

    qdd = np.diff(trace.qd, n=1, axis=0) / dt  # (N-1, 14) rad/s²
    jerk = np.diff(trace.qd, n=2, axis=0) / dt**2  # (N-2, 14) rad/s³
    smoothness = float(np.mean(np.abs(qdd))) if n >= 2 else nan
    jerk_rms = float(np.sqrt(np.mean(jerk**2))) if n >= 3 else nan

    return {
        "tracking_error_cm": tracking,
        "tracking_error_p95_cm": tracking_p95,
        "orientation_error_deg": orientation,
        "smoothness_rad_s2": smoothness,
        "jerk": jerk_rms,
        "torque_nm": float(np.mean(np.abs(trace.tau))) if n else nan,
        "energy_j": float(np.sum(np.abs(trace.tau * trace.qd)) * dt),
        "success": 1.0 if trace.success else 0.0,
        "duration_s": n * dt,
    }


# --------------------------------------------------------------------------------------------
# Statistics
# --------------------------------------------------------------------------------------------


def _betacf(a: float, b: float, x: float) -> float:
    """Continued fraction of the incomplete beta function (modified Lentz), ~1e-15 relative."""
    tiny = 1e-300
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c = 1.0
    d = 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 10_000):
        m2 = 2 * m
        aa = m * (b - m) * x / ((qam + m2) * (a + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        h *= d * c
        aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < 1e-15:
            break
    return h


def _betainc(a: float, b: float, x: float) -> float:
    """Regularised incomplete beta function I_x(a, b) for a, b > 0 and 0 ≤ x ≤ 1."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    log_front = (
        math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x)
    )
    front = math.exp(log_front)
    if x < (a + 1.0) / (a + b + 2.0):
        return front * _betacf(a, b, x) / a
    return 1.0 - front * _betacf(b, a, 1.0 - x) / b


def student_t_sf(t: float, df: float) -> float:
    """Upper tail P(T > t) of Student's t with ``df`` > 0 degrees of freedom."""
    if df <= 0:
        raise ValueError(f"degrees of freedom must be positive, got {df}")
    tail2 = _betainc(0.5 * df, 0.5, df / (df + t * t))  # P(|T| > |t|)
    return 0.5 * tail2 if t >= 0 else 1.0 - 0.5 * tail2


def student_t_ppf(p: float, df: float) -> float:
    """Quantile of Student's t: the t with P(T ≤ t) = ``p``, for 0 < p < 1 and df > 0.

    Bisection on the exact tail (:func:`student_t_sf`) to 1e-12 relative; accuracy ~1e-10
    overall, e.g. ``student_t_ppf(0.975, 10)`` = 2.228138852.
    """
    if not 0.0 < p < 1.0:
        raise ValueError(f"p must lie in (0, 1), got {p}")
    if df <= 0:
        raise ValueError(f"degrees of freedom must be positive, got {df}")
    if p < 0.5:
        return -student_t_ppf(1.0 - p, df)
    if p == 0.5:
        return 0.0
    tail = 1.0 - p
    lo, hi = 0.0, 1.0
    while student_t_sf(hi, df) > tail:  # bracket: sf is decreasing in t
        lo, hi = hi, 2.0 * hi
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if student_t_sf(mid, df) > tail:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-12 * hi:
            break
    return 0.5 * (lo + hi)


def wilson_interval(successes: int, n: int, z: float = _Z95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion ``successes / n`` (95 % by default).

    Unlike the normal approximation it stays inside [0, 1] and is sensible at 0 % and 100 %.
    Returns (NaN, NaN) when n = 0.
    """
    if n <= 0:
        return (float("nan"), float("nan"))
    if not 0 <= successes <= n:
        raise ValueError(f"successes must lie in [0, n={n}], got {successes}")
    p = successes / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1.0 - p) / n + z2 / (4 * n * n))
    lo = 0.0 if successes == 0 else max(0.0, centre - half)  # exact 0 / 1 at the ends
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return (lo, hi)


def _valid(values: list[float] | Array) -> Array:
    x = np.asarray(values, dtype=float).ravel()
    return x[np.isfinite(x)]


def mean_ci95(values: list[float] | Array) -> dict[str, float | int | list[float]]:
    """Mean and 95 % Student-t interval of the finite entries of ``values``.

    Returns ``{"mean", "ci95": [lo, hi], "std", "n"}``; ``n`` counts the finite values. The
    interval is [NaN, NaN] for n < 2 (the mean is NaN for n = 0).
    """
    x = _valid(values)
    n = int(x.size)
    if n == 0:
        return {"mean": float("nan"), "ci95": [float("nan")] * 2, "std": float("nan"), "n": 0}
    mean = float(np.mean(x))
    if n < 2:
        return {"mean": mean, "ci95": [float("nan")] * 2, "std": float("nan"), "n": n}
    std = float(np.std(x, ddof=1))
    half = student_t_ppf(0.975, n - 1) * std / math.sqrt(n)
    return {"mean": mean, "ci95": [mean - half, mean + half], "std": std, "n": n}


def aggregate(episodes: list[dict[str, float]]) -> dict:
    """Aggregate per-episode metrics (from :func:`episode_metrics`) over one evaluation cell.

    Output::

        {"episodes": n,
         "success_rate": {"mean", "ci95": [lo, hi], "n"},            # Wilson score interval
         "tracking_error_cm": {"mean", "ci95", "std", "n", "p95", "p95_ci95"},
         "orientation_error_deg" | "smoothness_rad_s2" | "jerk" | "torque_nm" | "energy"
             | "duration_s": {"mean", "ci95", "std", "n"},
         ...}

    ``energy`` is aggregated from ``energy_j``; ``tracking_error_cm.p95`` is the mean of the
    per-episode ``tracking_error_p95_cm``. Units are those of the episode metrics. NaN episodes
    (e.g. never engaged) are left out of each metric and ``n`` counts the rest. Any other numeric
    per-episode key is aggregated as mean ± t interval under its own name. Every number is a plain
    Python float (NaN where undefined), ready for ``json.dump``.
    """
    out: dict = {"episodes": len(episodes)}
    # The required metrics first (present even for an empty cell), then any extra keys.
    keys = list(_AGGREGATE_NAMES)
    keys += [k for ep in episodes for k in ep if k not in _AGGREGATE_NAMES]
    keys = [k for k in dict.fromkeys(keys) if k != "tracking_error_p95_cm"]

    def column(k: str) -> list[float]:
        return [float(ep.get(k, float("nan"))) for ep in episodes]

    for key in keys:
        name = _AGGREGATE_NAMES.get(key, key)
        if key == "success":
            x = _valid(column(key))
            k = int(np.sum(x > 0.5))
            lo, hi = wilson_interval(k, int(x.size))
            mean = k / x.size if x.size else float("nan")
            out[name] = {"mean": mean, "ci95": [lo, hi], "n": int(x.size)}
            continue
        stats = mean_ci95(column(key))
        if key == "tracking_error_cm":  # p95 folded in: mean of the per-episode p95 values
            p95 = mean_ci95(column("tracking_error_p95_cm"))
            stats["p95"] = p95["mean"]
            stats["p95_ci95"] = p95["ci95"]
        out[name] = stats
    return out


def paired_difference(a: list[float], b: list[float]) -> dict[str, float | int | list[float]]:
    """Mean paired difference ``a − b`` with a 95 % Student-t interval.

    ``a[i]`` and ``b[i]`` are the same metric for the same episode seed under two controllers;
    pairs where either value is NaN are dropped. Returns ``{"mean", "ci95": [lo, hi], "std", "n"}``
    (in the metric's unit); an interval excluding 0 is a significant difference at the 5 % level.
    """
    a_arr = np.asarray(a, dtype=float).ravel()
    b_arr = np.asarray(b, dtype=float).ravel()
    if a_arr.shape != b_arr.shape:
        raise ValueError(
            f"paired_difference needs equal lengths (one value per seed), got {a_arr.size} "
            f"and {b_arr.size}"
        )
    keep = np.isfinite(a_arr) & np.isfinite(b_arr)
    return mean_ci95(a_arr[keep] - b_arr[keep])
