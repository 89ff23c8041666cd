"""The scripted human-like operator: a person with two VR controllers, simulated.

It emits :class:`~teleop_data.vr_input.ControllerFrame` s at the headset's rate (72, 80 or 90 Hz
with timestamp jitter and network latency) and uses the controllers as a person would: press grip
to engage an arm's clutch, move the hand along minimum-jerk segments (sometimes overshooting and
correcting), release and re-grip the clutch to re-centre a controller, squeeze the trigger to
close the gripper, press A to save the episode. It only *sees* the scene (hand and object poses
in the torso frame) with a reaction delay, and corrects what it sees: if the robot hand hangs
below where it should be, it moves the controller further, slowly, like a person would. It never
reads controller internals (IK, PD targets, clutch latches).

A task script is a generator (see :meth:`ScriptedOperator.script`): every ``yield`` advances the
operator by one frame. The motion helpers (:meth:`move`, :meth:`track`, :meth:`wait`) are
generators too, so a script reads like the instructions one would give a person.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable, Generator, Iterator
from dataclasses import dataclass

import numpy as np

from teleop_data.sim import SceneState
from teleop_data.transforms import (
    R_ZUP_FROM_YUP,
    basis_axis_quat,
    norm3,
    quat_angle,
    quat_conj,
    quat_mul,
    quat_mul_floats,
    quat_normalize,
    quat_slerp_floats,
    slerp_path,
    vec_norm,
)
from teleop_data.vr_input import ControllerFrame, HandInput

LEFT, RIGHT = 0, 1
_LEFT_FACE = frozenset({"X", "Y"})
_RIGHT_FACE = frozenset({"A", "B"})
HISTORY_LEN = 128
"""Longest perception and plan history an operator keeps; past it the older half is dropped, so
1.3–2.6 s of 50 Hz scenes stay: far more than a reaction delay."""
_NO_BUTTONS: frozenset[str] = frozenset()
Steps = Generator[None, None, None]
PoseFn = Callable[[SceneState], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class OperatorConfig:
    """How human the operator is. Units: Hz, s, m, rad."""

    rates_hz: tuple[float, ...] = (72.0, 80.0, 90.0)
    timestamp_jitter_s: float = 0.0015
    latency_s: tuple[float, float] = (0.004, 0.014)
    reaction_delay_s: tuple[float, float] = (0.15, 0.25)
    tremor_hz: tuple[float, float] = (8.0, 12.0)
    tremor_amp_m: tuple[float, float] = (0.0004, 0.0012)
    tremor_amp_rad: float = 0.002
    speed_mps: tuple[float, float] = (0.16, 0.24)
    overshoot_prob: float = 0.35
    overshoot_m: tuple[float, float] = (0.004, 0.015)
    regrip_prob: float = 0.2
    correction_gain: float = 2.5
    """1/s: how fast the operator removes a seen hand-position error."""
    correction_limit_m: float = 0.06

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            values = value if isinstance(value, tuple) else (value,)
            for v in values:
                if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                    raise ValueError(
                        f"OperatorConfig.{name} must hold finite numbers, got {value!r}"
                    )
        if not self.rates_hz or any(r <= 0 for r in self.rates_hz):
            raise ValueError(f"OperatorConfig.rates_hz must be positive, got {self.rates_hz}")
        for name in ("timestamp_jitter_s", "tremor_amp_rad", "correction_limit_m"):
            if getattr(self, name) < 0:
                raise ValueError(f"OperatorConfig.{name} must be ≥ 0, got {getattr(self, name)}")
        for name in (
            "latency_s",
            "reaction_delay_s",
            "tremor_hz",
            "tremor_amp_m",
            "speed_mps",
            "overshoot_m",
        ):
            lo, hi = getattr(self, name)
            if not (0 <= lo <= hi):
                raise ValueError(f"OperatorConfig.{name} must satisfy 0 ≤ lo ≤ hi, got {(lo, hi)}")
        for name in ("overshoot_prob", "regrip_prob"):
            p = getattr(self, name)
            if not 0 <= p <= 1:
                raise ValueError(f"OperatorConfig.{name} must be in [0, 1], got {p}")
        if self.correction_gain < 0:
            raise ValueError(
                f"OperatorConfig.correction_gain must be ≥ 0, got {self.correction_gain}"
            )


def _uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    """``rng.uniform(lo, hi)`` bit for bit (numpy computes ``lo + (hi - lo) * u`` from one
    ``random()`` draw), at a third of its call overhead: it runs several times per frame."""
    return lo + (hi - lo) * rng.random()


def _distance(a: np.ndarray, b: np.ndarray) -> float:
    """``vec_norm(a - b)`` of two 3-vectors (m), in Python floats (the same doubles)."""
    (a0, a1, a2), (b0, b1, b2) = a.tolist(), b.tolist()
    return norm3(a0 - b0, a1 - b1, a2 - b2)


def min_jerk(s: float) -> float:
    """Minimum-jerk time scaling: 0 → 0, 1 → 1, zero velocity and acceleration at both ends."""
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


def hand_quat(yaw: float = 0.0, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """Torso-frame hand orientation: yaw about z, then pitch about the hand's y, then roll about
    its x (a positive pitch points the fingers down)."""
    # The products of axis_angle_to_quat about z, y and x, in Python floats (the same doubles;
    # the door operator builds one every frame).
    q = quat_mul_floats(basis_axis_quat(2, yaw), basis_axis_quat(1, pitch))
    return np.array(quat_mul_floats(q, basis_axis_quat(0, roll)))


class ScriptedOperator:
    """Base class: frame timing, perception delay, tremor, clutch use; subclasses write
    :meth:`script`."""

    task: str = ""

    def __init__(self, config: OperatorConfig | None = None) -> None:
        self.config = config or OperatorConfig()

    # ------------------------------------------------------------------ InputSource
    def reset(self, scene: SceneState, rng: np.random.Generator) -> None:
        c = self.config
        self.rng = rng
        self.rate = float(rng.choice(c.rates_hz))
        self.dt = 1.0 / self.rate
        self.delay = float(rng.uniform(*c.reaction_delay_s))
        self.speed = float(rng.uniform(*c.speed_mps))
        self.seq = 0
        self.t = scene.t  # operator (device) clock = sim clock; frames carry it as device_time
        self._next_frame_t = scene.t + self.dt
        # The frame-timing draws are _uniform(lo, hi) = lo + (hi − lo)·random(), their spans
        # computed once (the same doubles; they run several times per frame).
        (lat_lo, lat_hi), j = c.latency_s, c.timestamp_jitter_s
        self._latency = (lat_lo, lat_hi - lat_lo)
        self._jitter = (-j, j - -j)
        self._history: list[SceneState] = [scene]
        self._history_t: list[float] = [scene.t]
        # Controller poses in the WebXR frame: hands held comfortably in front of the chest.
        self.ctrl_pos = np.array([[-0.2, 1.2, -0.35], [0.2, 1.2, -0.35]])
        self.ctrl_quat = np.array([[1.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]])
        self.ctrl_home = self.ctrl_pos.copy()
        self.grip = np.zeros(2)
        self.trigger = np.zeros(2)
        self.pressed: set[str] = set()
        # What the operator intends the robot hand to do (torso frame).
        self.plan_pos = scene.hand_pos.copy()
        self.plan_quat = scene.hand_quat.copy()
        self.correction = np.zeros((2, 3))
        self._sent_pos = self.plan_pos.copy()
        self._sent_quat = self.plan_quat.copy()
        self._plan_hist: list[np.ndarray] = []
        self._plan_hist_t: list[float] = []
        self._correcting = np.zeros(2, dtype=bool)
        self.engaged_belief = np.zeros(2, dtype=bool)
        self.tremor_f = rng.uniform(*c.tremor_hz, size=(2, 3))
        self.tremor_a = rng.uniform(*c.tremor_amp_m, size=(2, 3))
        self.tremor_phase = rng.uniform(0, 2 * np.pi, size=(2, 3))
        self.finished = False
        self.log: list[tuple[float, str]] = []
        self._script: Iterator[None] = self.script()

    def poll(self, t: float, scene: SceneState) -> list[ControllerFrame]:
        self.observe_scene(scene)
        frames: list[ControllerFrame] = []
        while self.frame_due(t):
            self.begin_frame()
            self._visual_correction()
            self._drive_controllers()
            frames.append(self._emit())
            self.end_frame()
        return frames

    # The steps of :meth:`poll`, public so that a batch of operators (``teleop_data.vector.
    # operators``) can run the per-frame numerics of many of them at once, in the same order.
    def observe_scene(self, scene: SceneState) -> None:
        """Remember what is seen at this control tick (the perception history)."""
        self._history.append(scene)
        self._history_t.append(scene.t)
        if len(self._history) > HISTORY_LEN:
            del self._history[: HISTORY_LEN // 2], self._history_t[: HISTORY_LEN // 2]

    def frame_due(self, t: float) -> bool:
        """Whether the next frame has arrived by control time ``t`` (s); draws its latency."""
        lo, span = self._latency
        return not self._next_frame_t + (lo + span * self.rng.random()) > t

    def begin_frame(self) -> None:
        """Start the next frame: advance the clock and the script by one frame."""
        self.t = self._next_frame_t
        self.seq += 1
        if not self.finished:
            try:
                next(self._script)
            except StopIteration:
                self.finished = True

    def end_frame(self) -> None:
        """Schedule the frame after this one (rate plus timestamp jitter)."""
        lo, span = self._jitter
        self._next_frame_t += self.dt + (lo + span * self.rng.random())

    # ------------------------------------------------------------------ perception
    def see(self) -> SceneState:
        """The newest scene state at least one reaction delay old."""
        i = bisect.bisect_right(self._history_t, self.t - self.delay)
        return self._history[max(i - 1, 0)]

    # ------------------------------------------------------------------ per frame
    def _visual_correction(self) -> None:
        """Integrate the seen error between where a hand should have been and where it was."""
        self.record_plan()
        planned_then, seen_pos = self.correction_inputs()
        c = self.config
        for k in range(2):
            if not (self._correcting[k] and self.engaged_belief[k]):
                continue
            err = planned_then[k] - seen_pos[k]
            self.correction[k] += c.correction_gain * err * self.dt
            n = vec_norm(self.correction[k])
            if n > c.correction_limit_m:
                self.correction[k] *= c.correction_limit_m / n

    def record_plan(self) -> None:
        """Remember this frame's intended hand positions (for the visual correction)."""
        self._plan_hist.append(self.plan_pos.copy())
        self._plan_hist_t.append(self.t)
        if len(self._plan_hist) > HISTORY_LEN:
            del self._plan_hist[: HISTORY_LEN // 2], self._plan_hist_t[: HISTORY_LEN // 2]

    def correction_inputs(self) -> tuple[np.ndarray, np.ndarray]:
        """(planned (2, 3) m, seen (2, 3) m): the intended hand positions at the instant of the
        scene now seen, and the hand positions in that scene (torso frame)."""
        seen = self.see()
        i = bisect.bisect_right(self._plan_hist_t, seen.t)
        return self._plan_hist[max(i - 1, 0)], seen.hand_pos

    def _drive_controllers(self) -> None:
        """Move each controller by the change of what the operator intends, mapped from the
        robot frame to WebXR (a person moves their hand the way they want the robot's to go)."""
        want_pos = self.plan_pos + self.correction
        for k in range(2):
            if np.array_equal(want_pos[k], self._sent_pos[k]) and np.array_equal(
                self.plan_quat[k], self._sent_quat[k]
            ):
                continue
            dp = want_pos[k] - self._sent_pos[k]
            dq = quat_mul(self.plan_quat[k], quat_conj(self._sent_quat[k]))
            if self.grip[k] > 0.5:
                self.ctrl_pos[k] += R_ZUP_FROM_YUP.T @ dp
                dq_xr = np.concatenate([[dq[0]], R_ZUP_FROM_YUP.T @ dq[1:]])
                self.ctrl_quat[k] = quat_normalize(quat_mul(dq_xr, self.ctrl_quat[k]))
            self._sent_pos[k] = want_pos[k]
            self._sent_quat[k] = self.plan_quat[k]

    def _emit(self) -> ControllerFrame:
        phase = 2 * np.pi * self.tremor_f * self.t + self.tremor_phase  # (2, 3)
        trem = self.tremor_a * np.sin(phase)
        # Rotational tremor: a small rotation vector at the same frequencies.
        half = (0.5 * self.config.tremor_amp_rad) * np.sin(0.9 * phase[:, ::-1])
        hands = []
        for k, buttons in ((LEFT, _LEFT_FACE), (RIGHT, _RIGHT_FACE)):
            hx, hy, hz = half[k].tolist()
            n = math.sqrt(1.0 + hx * hx + hy * hy + hz * hz)
            rot = np.array([1.0 / n, hx / n, hy / n, hz / n])
            pressed = frozenset(self.pressed & buttons) if self.pressed else _NO_BUTTONS
            hands.append(
                HandInput.trusted(
                    self.ctrl_pos[k] + trem[k],
                    quat_mul(rot, self.ctrl_quat[k]),
                    float(self.grip[k]),
                    float(self.trigger[k]),
                    pressed,
                )
            )
        return ControllerFrame(left=hands[0], right=hands[1], device_time=self.t, seq=self.seq)

    # ------------------------------------------------------------------ actions
    def note(self, text: str) -> None:
        self.log.append((self.t, text))

    def engage(self, arms: tuple[int, ...]) -> Steps:
        """Press grip on ``arms``; the intended pose restarts from where the hand is seen."""
        seen = self.see()
        for k in arms:
            self.grip[k] = 1.0
            self.plan_pos[k] = seen.hand_pos[k]
            self.plan_quat[k] = seen.hand_quat[k]
            self._sent_pos[k] = seen.hand_pos[k]
            self._sent_quat[k] = seen.hand_quat[k]
            self.correction[k] = 0.0
            self.engaged_belief[k] = True
            self._correcting[k] = True
        yield from self.wait(self.delay)

    def release(self, arms: tuple[int, ...]) -> Steps:
        for k in arms:
            self.grip[k] = 0.0
            self.engaged_belief[k] = False
            self._correcting[k] = False
        yield from self.wait(0.1)

    def regrip(self, k: int) -> Steps:
        """Clutch ratchet: let go, bring the controller back towards a comfortable spot, grab
        again. The robot hand holds meanwhile and the clutch re-latches on the new press."""
        self.note(f"regrip arm {k}")
        yield from self.release((k,))
        start = self.ctrl_pos[k].copy()
        goal = start + 0.7 * (self.ctrl_home[k] - start)
        n = max(1, int(0.4 / self.dt))
        for i in range(n):
            self.ctrl_pos[k] = start + (goal - start) * min_jerk((i + 1) / n)
            yield
        yield from self.wait(0.1)
        yield from self.engage((k,))

    def set_trigger(self, arms: tuple[int, ...], value: float, duration: float = 0.3) -> Steps:
        start = self.trigger.copy()
        n = max(1, int(duration / self.dt))
        for i in range(n):
            for k in arms:
                self.trigger[k] = start[k] + (value - start[k]) * (i + 1) / n
            yield

    def press(self, button: str) -> Steps:
        self.pressed.add(button)
        yield from self.wait(0.08)
        self.pressed.discard(button)
        yield from self.wait(0.05)

    def wait(self, duration: float) -> Steps:
        for _ in range(max(1, int(round(duration / self.dt)))):
            yield

    def wait_until(
        self, cond: Callable[[SceneState], bool], timeout: float
    ) -> Generator[None, None, bool]:
        t_end = self.t + timeout
        while self.t < t_end:
            if cond(self.see()):
                return True
            yield
        return False

    def move(
        self,
        goals: dict[int, tuple[np.ndarray, np.ndarray]],
        speed: float | None = None,
        min_duration: float = 0.5,
        overshoot: bool = True,
        settle: float = 0.3,
        settle_tol: float = 0.006,
    ) -> Steps:
        """Minimum-jerk move of the intended hand poses to ``goals`` (torso frame), maybe with an
        overshoot that is then corrected, then a settle while the operator watches the error."""
        c = self.config
        v = speed or self.speed
        start = {k: (self.plan_pos[k].copy(), self.plan_quat[k].copy()) for k in goals}
        dist = max(vec_norm(g[0] - start[k][0]) for k, g in goals.items())
        ang = max(quat_angle(g[1], start[k][1]) for k, g in goals.items())
        duration = max(min_duration, dist / v, ang / 1.5)
        ends = {}
        for k, (gp, gq) in goals.items():
            end = gp.copy()
            if overshoot and dist > 0.05 and self.rng.random() < c.overshoot_prob:
                direction = (gp - start[k][0]) / max(np.linalg.norm(gp - start[k][0]), 1e-9)
                end = gp + direction * self.rng.uniform(*c.overshoot_m)
            ends[k] = (end, gq)
        yield from self._segment(start, ends, duration)
        if any(not np.allclose(ends[k][0], goals[k][0]) for k in goals):
            yield from self._segment(
                {k: (self.plan_pos[k].copy(), self.plan_quat[k].copy()) for k in goals},
                goals,
                0.3 + self.delay,
            )
        yield from self.settle(tuple(goals), settle, settle_tol)

    def _segment(self, start, ends, duration: float) -> Steps:
        """Minimum-jerk segment of the intended poses from ``start`` to ``ends`` (per arm:
        position (3,) m, wxyz quaternion), read once at its start, over ``duration`` s."""
        n = max(1, int(math.ceil(duration / self.dt)))
        paths = []
        for k, (ep, eq) in ends.items():
            sp, sq = start[k]
            # Python floats: sp + dp·s element by element is numpy's arithmetic (the same
            # doubles) at a third of its per-frame cost.
            paths.append((k, sp.tolist(), (ep - sp).tolist(), slerp_path(sq, eq)))
        for i in range(n):
            s = min_jerk((i + 1) / n)
            for k, (p0, p1, p2), (d0, d1, d2), rot in paths:
                self.plan_pos[k] = (p0 + d0 * s, p1 + d1 * s, p2 + d2 * s)
                self.plan_quat[k] = rot(s)
            yield

    def settle(self, arms: tuple[int, ...], max_time: float, tol: float) -> Steps:
        """Hold still until each hand is seen within ``tol`` (m) of the plan, or time runs out."""
        t_end = self.t + max_time
        while self.t < t_end:
            seen = self.see()
            if all(_distance(seen.hand_pos[k], self.plan_pos[k]) < tol for k in arms):
                break
            yield

    def track(
        self,
        goal: Callable[[SceneState, float], dict[int, tuple[np.ndarray, np.ndarray]]],
        until: Callable[[SceneState], bool],
        timeout: float,
        max_speed: float = 0.15,
    ) -> Generator[None, None, bool]:
        """Follow a goal recomputed from what is seen (and the time spent, s), at a bounded
        speed, until ``until`` is seen true; returns whether it was."""
        t0 = self.t
        while self.t - t0 < timeout:
            seen = self.see()
            if until(seen):
                return True
            for k, (gp, gq) in goal(seen, self.t - t0).items():
                # In Python floats, numpy's doubles: step = goal − plan, its norm, step *= f,
                # plan + step.
                (g0, g1, g2), (p0, p1, p2) = gp.tolist(), self.plan_pos[k].tolist()
                s0, s1, s2 = g0 - p0, g1 - p1, g2 - p2
                n = norm3(s0, s1, s2)
                lim = max_speed * self.dt
                if n > lim:
                    f = lim / n
                    s0, s1, s2 = s0 * f, s1 * f, s2 * f
                self.plan_pos[k] = (p0 + s0, p1 + s1, p2 + s2)
                self.plan_quat[k] = quat_slerp_floats(
                    self.plan_quat[k].tolist(), gq.tolist(), min(1.0, 3.0 * self.dt)
                )
            yield
        return False

    def maybe_regrip(self, arms: tuple[int, ...]) -> Steps:
        """Now and then re-centre a controller that has travelled far from where it started."""
        for k in arms:
            far = vec_norm(self.ctrl_pos[k] - self.ctrl_home[k]) > 0.08
            if far and self.rng.random() < self.config.regrip_prob:
                yield from self.regrip(k)

    def finish(self, button: str = "A") -> Steps:
        """Save the episode (A) and stop doing anything."""
        yield from self.press(button)

    # ------------------------------------------------------------------ to override
    def script(self) -> Iterator[None]:
        raise NotImplementedError
