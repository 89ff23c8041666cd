"""One recorded episode → the frames of one or more dataset episodes ("pieces").

What each feature of the frame at grid time t holds (the control tick at t is the tick that
started at t; at 50 fps grid points are exactly the ticks, at lower rates every k-th tick):

- ``observation.*``: the observation that tick's controller acted on (measured before the tick);
  ``observation.hand`` is forward kinematics of the frame's ``observation.state`` (the same
  function the environment uses, :mod:`teleop_data.hand_kinematics`), so recordings made before
  it existed convert with it too.
- ``observation.effort``: the mean motor torque of the tick before (the recorded ``tau`` of
  tick i − 1; zeros at an episode's first tick), what the loop hands a controller as
  ``Observation.effort``, so recordings made before it existed convert with it too.
- ``observation.disturbance``: the disturbance observer's estimate run over the recorded ticks
  in order (:class:`teleop_data.dob.DisturbanceFeature` on ``observation.state`` and
  ``observation.effort``), what a ``policy:PATH`` that reads it computes in the loop.
- ``observation.ik``: the IK solution of the frame's ``observation.vr`` targets, the IK (mink)
  replayed over the recorded ticks as ``ik`` runs it: active arms where the clutch was engaged
  and the tick not held, integrated from the recorded ``q_command`` of the tick before.
- ``action``: the joint targets and feed-forward torques the PD received at that tick, after the
  safety layer (what the motors got; the controller's raw command stays in the MCAP); with
  ``action_source="expert"`` instead the expert's command for that tick's observation (the
  DAgger label ``record-session --expert`` records, before any safety layer).
- ``privileged.wrench``: the true external wrench at each palm during that tick (world frame).
- ``privileged.hand_pose``: the true palm poses at the end of that tick (torso frame), i.e. how
  the arm responded to the action; the environment pairs target and hand the same way.
- ``privileged.dynamics``: the episode's dynamics parameters (constant).

Resampling (see :mod:`conversions.resample`): joints, positions and wrenches lerp; quaternions
slerp; commands and flags (``action``, ``observation.task``) last at or before t. A grid point
without its tick (the recorder dropped it) is filled by those policies only if the gap between
the neighbouring ticks is at most ``max_tick_gap_s`` (default two control periods: one missing
tick), and the fill is counted and reported; a longer gap splits the episode, and pieces shorter
than ``min_piece_s`` are dropped, each with a message.
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass, field

import numpy as np

from conversions.errors import RecordingError
from conversions.features import QUAT_SLICES
from conversions.recording import EpisodeRecording
from conversions.resample import grid, last_at_or_before, lerp_at, slerp_at, split_on_gaps
from teleop_data.contract import (
    ACTION,
    ARM_JOINTS,
    DYNAMICS_PARAMS,
    OBS_DISTURBANCE,
    OBS_EFFORT,
    OBS_ENV,
    OBS_HAND,
    OBS_IK,
    OBS_STATE,
    OBS_TASK,
    OBS_VR,
    PRIV_DYNAMICS,
    PRIV_HAND_POSE,
    PRIV_WRENCH,
    unpack_vr,
)
from teleop_data.dob import DisturbanceFeature
from teleop_data.hand_kinematics import HandKinematics
from teleop_data.ik import ArmIK
from teleop_data.robot import PDGains
from teleop_data.tasks import make_task

ACTION_SOURCES = ("executed", "expert")
"""Where ``action`` comes from: ``executed`` (what the PD received) or ``expert`` (the labels)."""


def action_values(rec: EpisodeRecording, source: str = "executed") -> np.ndarray:
    """(n, 28) action per recorded tick: joint targets (rad) then τ_ff (N·m), from ``source``
    (see :data:`ACTION_SOURCES`). RecordingError when ``expert`` is asked of a file without
    labels."""
    ticks = rec.ticks
    if source == "executed":
        return np.concatenate([ticks.q_command, ticks.tau_ff], axis=1)
    if source != "expert":
        raise ValueError(f"unknown action source {source!r}; valid: {', '.join(ACTION_SOURCES)}")
    if ticks.expert_q_command is None or ticks.expert_tau_ff is None:
        raise RecordingError(
            rec.path,
            "has no expert labels (it was recorded without `record-session --expert SPEC`): "
            "convert it with --action-source executed, or leave it out",
        )
    return np.concatenate([ticks.expert_q_command, ticks.expert_tau_ff], axis=1)


def previous_tick_torque(ticks) -> np.ndarray:
    """(n, 14) ``observation.effort`` per recorded tick: the mean motor torque (N·m) of the
    tick before it, zeros for the first recorded tick. Where the tick before was not recorded
    (a drop), the newest recorded one before it stands in."""
    out = np.zeros_like(ticks.tau)
    out[1:] = ticks.tau[:-1]
    return out


@dataclass(frozen=True)
class ResampleConfig:
    """Grid and maximum ages. ``fps`` Hz must divide the recording's control rate;
    ``max_tick_gap_s`` s is the longest gap between consecutive recorded ticks that is bridged
    (≥ one control period); ``min_piece_s`` s is the shortest piece kept after a split."""

    fps: int = 50
    max_tick_gap_s: float = 0.04
    min_piece_s: float = 1.0

    def __post_init__(self) -> None:
        if isinstance(self.fps, bool) or not isinstance(self.fps, int) or self.fps <= 0:
            raise ValueError(f"ResampleConfig.fps must be a positive integer, got {self.fps!r}")
        if not (math.isfinite(self.max_tick_gap_s) and self.max_tick_gap_s > 0):
            raise ValueError(
                f"ResampleConfig.max_tick_gap_s must be > 0 s, got {self.max_tick_gap_s!r}"
            )
        if not (math.isfinite(self.min_piece_s) and self.min_piece_s >= 0):
            raise ValueError(f"ResampleConfig.min_piece_s must be ≥ 0 s, got {self.min_piece_s!r}")

    def step_ns(self, control_period_ns: int) -> int:
        """Grid period in ns; raises ValueError unless ``fps`` divides the control rate."""
        control_hz = 1e9 / control_period_ns
        step = control_period_ns * round(control_hz / self.fps)
        if round(control_hz / self.fps) < 1 or abs(step * self.fps - 1e9) > 0.5:
            ok = [f for f in range(round(control_hz), 0, -1) if round(control_hz) % f == 0]
            raise ValueError(
                f"fps {self.fps} does not divide the control rate {control_hz:g} Hz; "
                f"use one of {', '.join(map(str, ok))}"
            )
        return int(step)


@dataclass
class Piece:
    """Frames of one dataset episode cut from a recording: ticks ``[first_tick, end_tick)``."""

    index: int
    first_tick: int
    end_tick: int
    t_ns: np.ndarray  # (n,) int64 grid times since the episode start
    frames: dict[str, np.ndarray]  # feature → (n, D) float32
    filled: int = 0  # grid points whose tick was missing, bridged by the resampling policies

    @property
    def n_frames(self) -> int:
        return int(self.t_ns.size)


@dataclass
class EpisodePieces:
    """The pieces of one recording, the ticks dropped with short pieces, and what happened."""

    pieces: list[Piece] = field(default_factory=list)
    dropped_ticks: int = 0
    messages: list[str] = field(default_factory=list)


def episode_dynamics(rec: EpisodeRecording) -> tuple[np.ndarray, str]:
    """``privileged.dynamics`` (9,) in :data:`DYNAMICS_PARAMS` order and where it came from:
    ``recorded`` (an episode metadata entry ``dynamics``, a JSON object of those names) or
    ``nominal`` (no randomisation recorded: unit scales, zero latency and noise, the door
    resistance from the layout, the task's object mass; kp/kd scales from the recorded gains)."""
    raw = rec.info.episode.get("dynamics")
    if raw:
        try:
            d = json.loads(raw)
            return np.array([float(d[k]) for k in DYNAMICS_PARAMS]), "recorded"
        except (ValueError, KeyError, TypeError) as e:
            raise RecordingError(
                rec.path,
                "episode metadata 'dynamics' must be a JSON object with "
                f"{', '.join(DYNAMICS_PARAMS)} ({e})",
            ) from e
    nominal = PDGains()
    scales = []
    try:
        gains = json.loads(rec.info.episode.get("gains", "") or "{}")
    except ValueError:
        gains = {}
    for key in ("kp", "kd"):
        got = gains.get(key)
        ref = np.asarray(getattr(nominal, key), dtype=float)
        if got is not None and len(got) == ref.size:
            scales.append(float(np.mean(np.asarray(got, dtype=float) / ref)))
        else:
            scales.append(1.0)
    task = make_task(rec.info.task)
    values = {
        "mass_scale": 1.0,
        "friction": 1.0,
        "kp_scale": scales[0],
        "kd_scale": scales[1],
        "latency_s": 0.0,
        "encoder_noise_rad": 0.0,
        "door_resistance_n": float(rec.info.layout.get("resistance_n", task.resistance_n())),
        "object_mass_kg": float(task.object_mass_kg()),
        "damping_scale": 1.0,
    }
    return np.array([values[k] for k in DYNAMICS_PARAMS]), "nominal"


def _poses_at(t: np.ndarray, x: np.ndarray, g: np.ndarray, quats: tuple[slice, ...]) -> np.ndarray:
    """Lerp ``x`` (n, D) onto ``g``, slerping the quaternion slices."""
    out = lerp_at(t, x, g)
    for s in quats:
        out[:, s] = slerp_at(t, x[:, s], g)
    return out


@functools.cache
def _hand_kinematics() -> HandKinematics:
    """One forward-kinematics model per process, for ``observation.hand`` of every frame."""
    return HandKinematics()


@functools.cache
def _arm_ik() -> ArmIK:
    """One IK solver per process, for ``observation.ik`` (reset at every episode)."""
    return ArmIK()


def ik_solutions(ticks) -> np.ndarray:
    """(n, 14) ``observation.ik`` per recorded tick (rad): the IK replayed from the episode's
    first measured joints, each tick solving for its ``observation.vr`` targets with the arms
    that were engaged and not held, then told the ``q_command`` that tick executed."""
    ik = _arm_ik()
    out = np.empty((len(ticks), 14))
    if not len(ticks):
        return out
    ik.reset(ticks.state[0, :14])
    active = ticks.engaged & ~ticks.held
    for i in range(len(ticks)):
        pos, quat = unpack_vr(ticks.vr[i])
        out[i] = ik.solve(pos, quat, active=active[i])
        ik.follow(ticks.q_command[i])
    return out


@functools.cache
def _disturbance() -> DisturbanceFeature:
    """One observer (its nominal arm model) per process, for ``observation.disturbance``."""
    return DisturbanceFeature()


def build_pieces(
    rec: EpisodeRecording,
    config: ResampleConfig,
    dynamics: np.ndarray | None = None,
    action_source: str = "executed",
) -> EpisodePieces:
    """Cut ``rec`` into gap-free pieces and resample each onto the ``config.fps`` grid
    (``action`` from ``action_source``, see :func:`action_values`)."""
    name = rec.path.name
    period = rec.info.control_period_ns
    try:
        step = config.step_ns(period)
    except ValueError as e:
        raise RecordingError(rec.path, str(e)) from e
    ticks = rec.ticks
    if rec.wrench is None:
        raise RecordingError(rec.path, "no /teleop/wrench messages: privileged.wrench is unknown")
    if dynamics is None:
        dynamics, _ = episode_dynamics(rec)
    out = EpisodePieces()
    # Ticks count only with every tick-synchronous stream present.
    common, ti, wi = np.intersect1d(ticks.tick, rec.wrench.tick, return_indices=True)
    if common.size < ticks.tick.size:
        out.messages.append(
            f"{name}: {ticks.tick.size - common.size} tick(s) without a wrench message are "
            "treated as missing"
        )
    t = common.astype(np.int64) * period
    max_gap = int(round(config.max_tick_gap_s * 1e9))
    segments = _segments(name, common, t, period, max_gap, config, out.messages)
    # Per-feature sources, gathered once for the whole recording.
    effort = previous_tick_torque(ticks)
    sources = {
        OBS_VR: ticks.vr[ti],
        OBS_STATE: ticks.state[ti],
        OBS_TASK: ticks.task[ti],
        OBS_ENV: ticks.env[ti],
        OBS_EFFORT: effort[ti],
        OBS_DISTURBANCE: _disturbance().episode(ticks.state, effort)[ti],
        OBS_IK: ik_solutions(ticks)[ti],
        ACTION: action_values(rec, action_source)[ti],
        PRIV_WRENCH: rec.wrench.wrench[wi],
        PRIV_HAND_POSE: ticks.hand[ti],
    }
    for a, b in segments:
        t0, t_end = int(t[a]), int(t[b - 1]) + period
        dur = (t_end - t0) / 1e9
        if dur + 1e-9 < config.min_piece_s:
            out.dropped_ticks += b - a
            out.messages.append(
                f"{name}: ticks {int(common[a])}–{int(common[b - 1])} ({dur:.2f} s) are shorter "
                f"than the minimum piece {config.min_piece_s:g} s: dropped"
            )
            continue
        ts = t[a:b]
        g = grid(t0, t_end, step)
        filled = int(np.count_nonzero(~np.isin(g, ts)))
        frames = _resample_piece(
            rec, ts, g, {k: v[a:b] for k, v in sources.items()}, dynamics, max_gap
        )
        if filled:
            out.messages.append(
                f"{name}: {filled} grid point(s) had no tick of their own (dropped by the "
                f"recorder); filled from the neighbouring ticks (gap ≤ {config.max_tick_gap_s:g} s)"
            )
        out.pieces.append(
            Piece(
                index=len(out.pieces),
                first_tick=int(common[a]),
                end_tick=int(common[b - 1]) + 1,
                t_ns=g - t0,
                frames=frames,
                filled=filled,
            )
        )
    return out


def _segments(
    name: str,
    common: np.ndarray,
    t: np.ndarray,
    period: int,
    max_gap: int,
    config: ResampleConfig,
    messages: list[str],
) -> list[tuple[int, int]]:
    """(start, end) index ranges of the gap-free runs of the ticks ``common`` at ``t`` (ns),
    each split said in ``messages``."""
    if max_gap < period:
        raise ValueError(
            f"max_tick_gap_s {config.max_tick_gap_s} s is shorter than the control period "
            f"{period / 1e9:g} s: no two ticks would ever join"
        )
    segments = split_on_gaps(t, max_gap)
    for (_, prev_end), (next_start, _) in zip(segments[:-1], segments[1:], strict=True):
        last, first = int(common[prev_end - 1]), int(common[next_start])
        messages.append(
            f"{name}: ticks {last + 1}–{first - 1} missing ({(first - last) * period / 1e9:.3f} s "
            f"between recorded ticks, maximum age {config.max_tick_gap_s:g} s): split here"
        )
    return segments


def _resample_piece(
    rec: EpisodeRecording,
    ts: np.ndarray,
    g: np.ndarray,
    src: dict[str, np.ndarray],
    dynamics: np.ndarray,
    max_gap: int,
) -> dict[str, np.ndarray]:
    """One piece's features on the grid ``g`` (ns) from its ticks at ``ts`` (ns) and their
    per-feature values ``src``, as finite float32 (RecordingError names the first that is
    not)."""
    frames = {
        OBS_VR: _poses_at(ts, src[OBS_VR], g, QUAT_SLICES[OBS_VR]),
        OBS_STATE: lerp_at(ts, src[OBS_STATE], g),
        OBS_TASK: last_at_or_before(ts, src[OBS_TASK], g, max_gap),
        OBS_ENV: _poses_at(ts, src[OBS_ENV], g, QUAT_SLICES[OBS_ENV]),
        OBS_EFFORT: lerp_at(ts, src[OBS_EFFORT], g),
        OBS_DISTURBANCE: lerp_at(ts, src[OBS_DISTURBANCE], g),
        OBS_IK: lerp_at(ts, src[OBS_IK], g),
        ACTION: last_at_or_before(ts, src[ACTION], g, max_gap),
        PRIV_WRENCH: lerp_at(ts, src[PRIV_WRENCH], g),
        PRIV_HAND_POSE: _poses_at(ts, src[PRIV_HAND_POSE], g, QUAT_SLICES[PRIV_HAND_POSE]),
        PRIV_DYNAMICS: np.broadcast_to(dynamics, (g.size, dynamics.size)),
    }
    # observation.hand: forward kinematics of the frame's own (resampled) joint positions
    frames[OBS_HAND] = _hand_kinematics().observation(frames[OBS_STATE][:, : len(ARM_JOINTS)])
    for k, v in frames.items():
        v32 = np.ascontiguousarray(v, dtype=np.float32)
        if not np.isfinite(v32).all():
            row = int(np.flatnonzero(~np.isfinite(v32).all(axis=1))[0])
            raise RecordingError(
                rec.path, f"{k} is not finite at grid time {(g[row] - g[0]) / 1e9:.3f} s"
            )
        frames[k] = v32
    return frames
