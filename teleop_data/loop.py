"""The teleoperation loop: input → clutch → safety (input) → controller → safety (output) → PD.

The same loop runs the IK+PD baseline, a learned policy, ``evaluate`` and ``record-session``; a
recorder observes each :class:`TickRecord` and never feeds anything back.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple, Protocol

import numpy as np

from teleop_data.contract import Observation, pack_hand, pack_state, pack_task, pack_vr
from teleop_data.controllers import Controller
from teleop_data.robot import CONTROL_DT, TORQUE_LIMITS
from teleop_data.safety import InputVerdict, SafetyConfig, SafetyLayer
from teleop_data.sim import SceneState, TeleopSim
from teleop_data.vr_input import (
    ESTOP_BUTTONS,
    EVENT_BUTTONS,
    BimanualClutch,
    ButtonEdges,
    ClutchConfig,
    ControllerFrame,
)


class InputSource(Protocol):
    """Where controller frames come from (scripted operator, WebXR)."""

    def reset(self, scene: SceneState, rng: np.random.Generator) -> None: ...

    def poll(self, t: float, scene: SceneState) -> list[ControllerFrame]:
        """Frames that arrived by control time ``t`` (s) since the last poll, oldest first."""
        ...


@dataclass
class TickRecord:
    """Everything one control tick saw and did (true sim state where it says so)."""

    t: float
    frames: list[ControllerFrame]
    obs: Observation
    target_pos: np.ndarray  # (2,3) accepted clutch targets, torso frame
    target_quat: np.ndarray  # (2,4)
    engaged: np.ndarray  # (2,) bool
    grippers: np.ndarray  # (2,)
    q_command: np.ndarray  # (14,) joint targets sent to the PD
    tau_ff: np.ndarray  # (14,) feed-forward torques sent to the PD
    held: np.ndarray  # (2,) bool, safety holds
    reasons: tuple[str, ...]
    q: np.ndarray  # (14,) true joint positions after the tick
    qd: np.ndarray  # (14,)
    tau: np.ndarray  # (14,) mean motor torque during the tick
    hand_pos: np.ndarray  # (2,3) true palm poses after the tick
    hand_quat: np.ndarray  # (2,4)
    wrench: np.ndarray  # (12,)
    events: tuple[str, ...]
    success: bool  # success condition held long enough (latched)
    expert_q_command: np.ndarray | None = None  # (14,) DAgger label, rad (None: no expert)
    expert_tau_ff: np.ndarray | None = None  # (14,) DAgger label, N·m (None: no expert)
    link: np.ndarray | None = None  # (5,) over DDS: state age s, states, bad CRCs, weight, drops


MAX_DEVICE_LEAD_S = 10.0
"""A frame's device time may run ahead of the last accepted frame's by at most the control
clock's advance since then plus this (s); a frame beyond it (or non-finite) is a clock that
jumped, and is dropped before the clutch and the safety layer see it: once the safety layer's
clock had jumped, every later frame was "time went backwards" and the arms stayed held."""
MAX_DEVICE_TIME_S = 1e8
"""The first frame of an episode needs a finite device time within ±this (s, ~3 years)."""


class PendingTick(NamedTuple):
    """What :meth:`TeleopLoop.observe` saw, kept for :meth:`TeleopLoop.apply` of the same
    tick. ``obs`` stays last (callers read ``loop._pending[-1]``)."""

    t: float  # s, sim time at the start of the tick
    frames: list[ControllerFrame]  # frames that arrived during the tick, oldest first
    events: list[str]  # episode controls pressed during the tick ("save", "discard", ...)
    engaged: np.ndarray  # (2,) bool, clutch engaged per arm
    verdict: InputVerdict  # the safety layer's check of the targets
    obs: Observation  # what the controller acts on


@dataclass
class EpisodeStatus:
    success: bool = False
    outcome: str | None = None  # "save" | "discard" once the operator ends the episode
    marked: str | None = None  # "success" | "fail" when the operator marks it
    success_streak: int = 0
    events: list[tuple[float, str]] = field(default_factory=list)
    frames_dropped: int = 0  # frames whose device time leapt (see MAX_DEVICE_LEAD_S)
    estop: str | None = None  # the button that asked for the e-stop (ESTOP_BUTTONS)


EXPERT_DRAW_STREAM = 0xDA66E5
"""Seeds the per-episode β draw apart from the episode's own stream: ``default_rng([seed,
EXPERT_DRAW_STREAM])``, so adding an expert changes nothing else about an episode."""


class TeleopLoop:
    """One robot, one task, one controller, one input source.

    With an ``expert`` (DAgger labels) the expert's command for the same observation is
    computed every tick and recorded in the :class:`TickRecord` (``expert_q_command``,
    ``expert_tau_ff``, before the safety layer). Who drives is drawn once per episode: the
    expert with probability ``beta`` (``expert_drives``), the controller otherwise (then the
    controller is not asked). Both are told the executed command (``sync``) every tick, so a
    stateful expert (IK) labels from the trajectory actually executed."""

    def __init__(
        self,
        sim: TeleopSim,
        controller: Controller,
        source: InputSource,
        safety: SafetyConfig | None = None,
        clutch: ClutchConfig | None = None,
        expert: Controller | None = None,
        beta: float = 0.0,
    ) -> None:
        if not (0.0 <= beta <= 1.0):
            raise ValueError(f"TeleopLoop beta must be in [0, 1], got {beta!r}")
        if beta > 0 and expert is None:
            raise ValueError("TeleopLoop beta > 0 mixes in the expert: pass an expert too")
        self.sim = sim
        self.controller = controller
        self.expert = expert
        self.beta = float(beta)
        self.expert_drives = False
        self.source = source
        ix = sim.index
        self.safety = SafetyLayer(safety or SafetyConfig(), ix.q_lower, ix.q_upper, TORQUE_LIMITS)
        sim.max_joint_speed = self.safety.config.max_joint_speed
        self.clutch = BimanualClutch(clutch)
        self.buttons = ButtonEdges()
        self.status = EpisodeStatus()
        self._frame_time: float | None = None
        self._frame_ref: tuple[float, float] | None = None  # last accepted (device, control) s
        self._dropped_note: list[str] = []
        self._grippers = np.zeros(2)
        self._effort = np.zeros(14)  # N·m: the previous tick's mean motor torque
        self._pending: PendingTick | None = None

    def reset(self, seed: int) -> dict:
        """Start an episode: seeded layout, home pose, clutch released; returns the layout."""
        rng = np.random.default_rng(seed)
        layout = self.sim.reset(rng)
        q, _ = self.sim.joint_state()
        pos, quat = self.sim.hand_poses()
        self.clutch.reset(pos, quat)
        self.buttons.reset()
        self.safety.reset(q, pos, quat, self.sim.t)
        self.controller.reset(q)
        if self.expert is not None:
            self.expert.reset(q)
            draw = np.random.default_rng([seed, EXPERT_DRAW_STREAM]).random()
            self.expert_drives = bool(draw < self.beta)
        self.status = EpisodeStatus()
        self._frame_time = None
        self._frame_ref = None
        self._dropped_note = []
        self._grippers = np.zeros(2)
        self._effort = np.zeros(14)
        self._pending = None
        self.source.reset(self.sim.scene_state(), np.random.default_rng(rng.integers(2**63)))
        return layout

    def observe(self) -> Observation:
        """First half of a tick: take the input that arrived, update the clutch, gate the
        targets, and build the observation a controller acts on."""
        sim = self.sim
        t = sim.t
        scene = sim.scene_state()
        frames = self.source.poll(t, scene)
        if frames:
            frames = self._keep_to_the_clock(frames, t)
        events: list[str] = []
        for f in frames:  # a press anywhere within the tick counts
            for b in self.buttons.update(f):
                if b in EVENT_BUTTONS:
                    events.append(EVENT_BUTTONS[b])
                elif b in ESTOP_BUTTONS and self.status.estop is None:
                    self.status.estop = b
        if frames:
            newest = frames[-1]
            states = self.clutch.update(newest, scene.hand_pos, scene.hand_quat)
            self._frame_time = newest.device_time
            for k, s in enumerate(states):
                if s.just_engaged:
                    self.safety.rebase(k, s.target_pos, s.target_quat)
            self._grippers = self.clutch.grippers()
        engaged = self.clutch.engaged()
        pos, quat = self.clutch.targets()
        verdict = self.safety.check_input(t, self._frame_time, pos, quat)
        q, qd = sim.joint_state()
        obs = Observation(
            vr=pack_vr(verdict.target_pos, verdict.target_quat),
            state=pack_state(q, qd),
            task=pack_task(sim.task.name, self._grippers, engaged),
            hand=pack_hand(scene.hand_pos, scene.hand_quat),  # FK of q (no encoder noise here)
            environment_state=sim.environment_state(),
            effort=self._effort.copy(),
        )
        self._pending = PendingTick(t, frames, events, engaged, verdict, obs)
        return obs

    def _keep_to_the_clock(self, frames: list[ControllerFrame], t: float) -> list[ControllerFrame]:
        """``frames`` without those whose device time leapt ahead of the control clock ``t`` s
        (see MAX_DEVICE_LEAD_S); each drop is counted and named in the tick's reasons."""
        ref = self._frame_ref
        kept = []
        for f in frames:
            d = f.device_time
            if ref is None:
                ok = abs(d) <= MAX_DEVICE_TIME_S
            else:
                ok = d - ref[0] <= t - ref[1] + MAX_DEVICE_LEAD_S
            if ok:
                ref = (d, t)
                kept.append(f)
            else:
                self.status.frames_dropped += 1
                self._dropped_note.append(
                    f"input: dropped frame {f.seq}: its device time {d:.6g} s leapt ahead of "
                    "the control clock"
                )
        self._frame_ref = ref
        return kept

    @property
    def active(self) -> np.ndarray:
        """(2,) bool: arms that follow their targets this tick (engaged, input accepted)."""
        pending = self._pending
        return pending.engaged & pending.verdict.ok

    def apply(self, q_cmd: np.ndarray, tau_ff: np.ndarray) -> TickRecord:
        """Second half of a tick: gate the command, run the PD and physics for one period."""
        if self._pending is None:
            raise RuntimeError("TeleopLoop.apply() needs observe() first in each tick")
        pending, self._pending = self._pending, None
        t, frames, events, engaged, verdict, obs = pending
        sim = self.sim
        safe = self.safety.filter_command(q_cmd, tau_ff, obs.state[:14], hold=~verdict.ok)
        self.controller.sync(safe.q_target)
        if self.expert is not None:
            self.expert.sync(safe.q_target)
        result = sim.step(safe.q_target, safe.tau_ff, self._grippers)
        self._effort = np.array(result.tau, dtype=float)
        for c in (self.controller, self.expert):  # TorqueObserving: ik_dob as either
            observe_torque = getattr(c, "observe_torque", None)
            if observe_torque is not None:
                observe_torque(result.tau)
        self._update_status(t, events)
        q1, qd1 = sim.joint_state()
        hp, hq = sim.hand_poses()
        return TickRecord(
            t=t,
            frames=frames,
            obs=obs,
            target_pos=np.array(verdict.target_pos),
            target_quat=np.array(verdict.target_quat),
            engaged=engaged.copy(),
            grippers=self._grippers.copy(),
            q_command=np.array(safe.q_target),
            tau_ff=np.array(safe.tau_ff),
            held=np.array(safe.held),
            reasons=verdict.reasons + safe.reasons + self._take_dropped_note(),
            q=q1,
            qd=qd1,
            tau=result.tau,
            hand_pos=hp,
            hand_quat=hq,
            wrench=sim.wrench(),
            events=tuple(events),
            success=self.status.success,
            link=sim.link_state(),
        )

    def _take_dropped_note(self) -> tuple[str, ...]:
        if not self._dropped_note:
            return ()
        note, self._dropped_note = tuple(self._dropped_note), []
        return note

    def tick(self) -> TickRecord:
        """Run one 50 Hz control tick with this loop's controller (and expert, if any)."""
        obs = self.observe()
        if self.expert is None:
            q_cmd, tau_ff = self.controller.act(obs, self.active)
            return self.apply(q_cmd, tau_ff)
        active = self.active
        label_q, label_tau = self.expert.act(obs, active)
        label_q, label_tau = np.array(label_q, dtype=float), np.array(label_tau, dtype=float)
        if self.expert_drives:
            q_cmd, tau_ff = label_q, label_tau
        else:
            q_cmd, tau_ff = self.controller.act(obs, active)
        rec = self.apply(q_cmd, tau_ff)
        rec.expert_q_command, rec.expert_tau_ff = label_q, label_tau
        return rec

    def _update_status(self, t: float, events: list[str]) -> None:
        st = self.status
        if self.sim.success():
            st.success_streak += 1
            if st.success_streak >= self.sim.task.success_hold_ticks:
                st.success = True
        else:
            st.success_streak = 0
        for e in events:
            st.events.append((t, e))
            if e in ("save", "discard") and st.outcome is None:
                st.outcome = e
            elif e == "mark_success":
                st.marked = "success"
            elif e == "mark_fail":
                st.marked = "fail"

    @property
    def done(self) -> bool:
        """The operator ended the episode (or pressed the e-stop), or its time ran out."""
        st = self.status
        return (
            st.outcome is not None
            or st.estop is not None
            or self.sim.t >= self.sim.task.max_duration_s - 1e-9
        )

    def run_episode(self, seed: int, on_tick=None) -> EpisodeStatus:
        """Reset with ``seed`` and tick until done; ``on_tick(record)`` sees every tick."""
        self.reset(seed)
        while not self.done:
            rec = self.tick()
            if on_tick is not None:
                on_tick(rec)
        return self.status


TICKS_PER_SECOND = int(round(1.0 / CONTROL_DT))
