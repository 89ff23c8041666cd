"""A G1 on DDS behind :class:`teleop_data.loop.TeleopLoop`'s sim seam.

:class:`DdsRobot` is a :class:`~teleop_data.sim.TeleopSim` whose MuJoCo scene is a twin of the
measured robot: :meth:`step` publishes the (already safety-gated) command on ``rt/arm_sdk``
through the :class:`~teleop_data.robot_dds.guard.CommandGuard`, waits for the tick's end
(it paces the loop to the wall clock, 50 Hz) and copies the newest ``rt/lowstate`` joints into
the twin, so everything the loop reads (joint state, hand poses by forward kinematics, the
scene) is the measured robot's. No external forces are simulated.

Against a real G1 the task objects stay where the task's layout put them (nothing measures
them) and the grippers are not commanded (``rt/arm_sdk`` carries the arms). Against the DDS sim
robot, once its sim-only ``sim/scene`` is heard (:mod:`teleop_data.robot_dds.sim_topics`), the
twin copies the sim robot's objects, door and fingers from it at every tick and publishes the
gripper closures on ``sim/grippers``, so the scene the operator sees is the one simulated.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from teleop_data.robot import CONTROL_DT, TORQUE_LIMITS, PDGains
from teleop_data.robot_dds.codec import MotorArrays, decode_state, encode_command, state_tick
from teleop_data.robot_dds.errors import RobotLinkError
from teleop_data.robot_dds.guard import CommandGuard, LinkSafetyConfig, Outgoing
from teleop_data.robot_dds.idl import LowCmd_, LowState_
from teleop_data.robot_dds.joints import ARM_SLOTS, WEIGHT_SLOT
from teleop_data.robot_dds.sim_topics import (
    SIM_GRIPPERS_TOPIC,
    SIM_SCENE_TOPIC,
    SimGrippers_,
    SimScene_,
    decode_scene,
    encode_grippers,
)
from teleop_data.robot_dds.transport import (
    ARM_SDK_TOPIC,
    LOWSTATE_TOPIC,
    DdsConfig,
    Inbox,
    Newest,
    RawWriter,
    Received,
    participant,
)
from teleop_data.sim import TeleopSim, TickResult
from teleop_data.tasks import Task

_log = logging.getLogger("teleop_data.robot_dds")


@dataclass
class LinkStats:
    """What the link saw, for the recording and the benchmark: per tick the newest state's
    age (s, local arrival to the tick), states received, bad CRCs, states missed (gaps in the
    states' ``tick``), commands published."""

    ages: list[float] = field(default_factory=list)
    states: int = 0
    bad_crc: int = 0
    drops: int = 0
    scenes: int = 0  # sim/scene samples copied into the twin (the sim robot only)
    trips: int = 0  # watchdog trips while commanding
    rearms: int = 0  # re-arms after a trip (a fresh stream for rearm_after_s)
    published: int = 0
    dry_run_logged: int = 0
    overruns: int = 0  # ticks whose step started after its deadline
    last: Outgoing | None = None


def command_arrays(out: Outgoing) -> MotorArrays:
    """The 35 motor slots of an arm_sdk command (arms at 15–28, weight at 29, rest zero)."""
    m = MotorArrays.zeros()
    m.q[ARM_SLOTS], m.dq[ARM_SLOTS], m.tau[ARM_SLOTS] = out.q, out.dq, out.tau
    m.kp[ARM_SLOTS], m.kd[ARM_SLOTS] = out.kp, out.kd
    m.q[WEIGHT_SLOT] = out.weight
    return m


class DdsRobot(TeleopSim):
    """The loop's robot, on DDS. ``dry_run`` publishes nothing and logs each command that
    would have been sent (at INFO, on ``teleop_data.robot_dds``). ``mirror_sim_scene``: copy
    the DDS sim robot's scene into the twin and command its grippers once its ``sim/scene``
    is heard (never heard from a G1); False ignores that topic."""

    def __init__(
        self,
        task: str | Task,
        *,
        dds: DdsConfig,
        link: LinkSafetyConfig | None = None,
        gains: PDGains | None = None,
        dry_run: bool = False,
        mirror_sim_scene: bool = True,
    ) -> None:
        super().__init__(task, gains=gains)
        self.link = link or LinkSafetyConfig()
        ix = self.index
        self.guard = CommandGuard(
            ix.q_lower, ix.q_upper, TORQUE_LIMITS, self.kp, self.kd, self.link
        )
        self.dry_run = bool(dry_run)
        self.stats = LinkStats()
        part = participant(dds)
        self._writer = RawWriter(part, ARM_SDK_TOPIC, LowCmd_)
        self._prev_tick: int | None = None
        self._inbox = Inbox(part, LOWSTATE_TOPIC, LowState_, on_sample=self._count_gaps)
        self.mirror_sim_scene = bool(mirror_sim_scene)
        self._scene_reader: Newest | None = None
        self._grip_writer: RawWriter | None = None
        if self.mirror_sim_scene:
            self._scene_reader = Newest(part, SIM_SCENE_TOPIC, SimScene_)
            self._grip_writer = RawWriter(part, SIM_GRIPPERS_TOPIC, SimGrippers_)
        self._scene_seen = False  # a sim/scene was heard: the robot is the DDS sim robot
        self._world_qpos = np.setdiff1d(np.arange(self.model.nq), ix.qpos)
        self._world_dof = np.setdiff1d(np.arange(self.model.nv), ix.dof)
        self._fresh: Received | None = None  # newest state applied to the twin
        self._fresh_since: float | None = None  # monotonic s since the stream is fresh again
        self._may_rearm = False  # a watchdog trip (not a stop) may re-arm
        self._deadline = 0.0
        self._tau = np.zeros(14)
        self._closed = False

    # ------------------------------------------------------------------ episode
    def reset(self, seed: int | np.random.Generator) -> dict:
        """The task layout, then the twin at the measured pose; arms the guard. Raises
        RobotLinkError when no valid state arrives within ``startup_timeout_s``."""
        layout = super().reset(seed)
        got = self._wait_for_state(self.link.startup_timeout_s)
        self.guard.arm(self.data.qpos[self.index.qpos])
        self._may_rearm, self._fresh_since = False, None
        self._deadline = time.monotonic() + CONTROL_DT
        _log.info("link: fresh state (age %.1f ms), armed", 1e3 * (time.monotonic() - got.arrived))
        return layout

    def _wait_for_state(self, timeout_s: float) -> Received:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            got = self._inbox.latest()
            if got is not None and time.monotonic() - got.arrived < self.link.state_timeout_s:
                if self._apply_state(got):
                    return got
            time.sleep(0.002)
        raise RobotLinkError(
            f"no valid {LOWSTATE_TOPIC} within {timeout_s:g} s ({self._inbox.count} received, "
            f"{self._inbox.bad_crc} with a bad CRC): is the robot (or sim-robot) on, on this "
            "DDS domain and network interface?"
        )

    def _apply_state(self, got: Received) -> bool:
        """Copy a state's arm joints into the twin; False (nothing changed) for a bad CRC or a
        non-finite value."""
        if not got.crc_ok:
            return False
        _, m, _ = decode_state(got.raw)
        q, dq, tau = m.q[ARM_SLOTS], m.dq[ARM_SLOTS], m.tau[ARM_SLOTS]
        if not (np.isfinite(q).all() and np.isfinite(dq).all() and np.isfinite(tau).all()):
            return False
        self.data.qpos[self.index.qpos] = q
        self.data.qvel[self.index.dof] = dq
        self.data.act[self.index.act_state] = q
        self._tau = tau
        self._fresh = got
        self._apply_scene()
        self.forward_kinematics()
        return True

    def _apply_scene(self) -> None:
        """Copy the newest ``sim/scene`` (the sim robot's objects, door, fingers: everything
        but the arm joints) into the twin; a sample of another scene's size is ignored."""
        raw = self._scene_reader.take() if self._scene_reader is not None else None
        if raw is None:
            return
        try:
            _, qpos, qvel = decode_scene(raw)
        except Exception:  # not a SimScene_: ignore it (sim only, nothing safety-relevant)
            return
        if qpos.shape != (self.model.nq,) or qvel.shape != (self.model.nv,):
            return
        if not (np.isfinite(qpos).all() and np.isfinite(qvel).all()):
            return
        self._scene_seen = True
        self.stats.scenes += 1
        self.data.qpos[self._world_qpos] = qpos[self._world_qpos]
        self.data.qvel[self._world_dof] = qvel[self._world_dof]

    def _count_gaps(self, got: Received) -> None:
        """On the inbox thread, every state as it arrives: a jump of the robot's ``tick`` by
        more than 1.5 state periods counts the states in between as dropped."""
        if not got.crc_ok:
            return
        tick = state_tick(got.raw)
        prev, self._prev_tick = self._prev_tick, tick
        if prev is None or tick <= prev:  # the first, or the robot restarted its clock
            return
        gap = (tick - prev) / self.link.state_period_ms
        if gap > 1.5:
            self.stats.drops += int(round(gap)) - 1

    # ------------------------------------------------------------------ stepping
    def step(self, q_target: np.ndarray, tau_ff: np.ndarray, grippers: np.ndarray) -> TickResult:
        """Publish one tick's command (arms only; grippers are not on arm_sdk), wait for the
        tick's end, then read the newest state into the twin."""
        self._watchdog()
        out = self.guard.next(q_target, tau_ff)
        if out is not None:
            self._send(out)
        if self._scene_seen and not self.dry_run:  # the sim robot's grippers
            self._grip_writer.write(encode_grippers(grippers))
        self._sleep_to_deadline()
        self._read_state()
        self.t += CONTROL_DT
        return TickResult(tau=self._tau.copy(), forces=np.zeros((2, 3)))

    def _watchdog(self) -> None:
        """Trip the guard on a state older than the bound or with a bad CRC (checked as it
        arrived); a non-finite state trips it when read (:meth:`_read_state`). After a trip,
        a stream fresh again for ``rearm_after_s`` re-arms the guard at the measured pose (a
        start as at an episode's: near command, ramp in). Cheap: it runs between the
        controller's output and the publish."""
        got = self._inbox.latest()
        now = time.monotonic()
        age = now - got.arrived if got is not None else float("inf")
        self.stats.ages.append(age)
        if got is not None and not got.crc_ok:
            self._trip("watchdog: state with a bad CRC")
        elif age > self.link.state_timeout_s:
            self._trip(
                f"watchdog: state {1e3 * age:.0f} ms old (> {1e3 * self.link.state_timeout_s:g})"
            )
        elif self._fresh_since is None:
            self._fresh_since = now
        elif self._may_rearm and self.guard.phase == "off":
            if now - self._fresh_since >= self.link.rearm_after_s - 1e-9:
                self._rearm(now - self._fresh_since)

    def _trip(self, reason: str) -> None:
        if self.guard.phase in ("armed", "ramp_in", "active"):  # not yet tripped or stopped
            self.stats.trips += 1
            self._may_rearm = True
        self._fresh_since = None
        self.guard.trip(reason)

    def _rearm(self, fresh_s: float) -> None:
        _log.warning(
            "link: state fresh again for %.2f s: re-armed at the measured pose (%s); the "
            "command must come within %.2f rad of it (release and grip again) to ramp in",
            fresh_s, self.guard.trip_reason, self.link.start_tolerance_rad,
        )  # fmt: skip
        self._may_rearm = False
        self.stats.rearms += 1
        self.guard.arm(self.data.qpos[self.index.qpos])

    def _send(self, out: Outgoing) -> None:
        self.stats.last = out
        for r in out.reasons:
            _log.warning("%s", r)
        raw = encode_command(command_arrays(out), mode=0)
        if self.dry_run:
            self.stats.dry_run_logged += 1
            _log.info(
                "dry run: would publish %s: weight %.3f, phase %s, q %s, tau %s",
                ARM_SDK_TOPIC, out.weight, out.phase,
                np.round(out.q, 4).tolist(), np.round(out.tau, 3).tolist(),
            )  # fmt: skip
            return
        self._writer.write(raw)
        self.stats.published += 1

    def _sleep_to_deadline(self) -> None:
        now = time.monotonic()
        if now > self._deadline + CONTROL_DT:  # a tick behind: restart the clock from now
            self.stats.overruns += 1
            self._deadline = now
        elif self._deadline > now:
            time.sleep(self._deadline - now)
        self._deadline += CONTROL_DT

    def _read_state(self) -> None:
        got = self._inbox.latest()
        self.stats.states, self.stats.bad_crc = self._inbox.count, self._inbox.bad_crc
        if got is not None and got is not self._fresh and got.crc_ok:
            if not self._apply_state(got):
                self._trip("watchdog: state with a non-finite value")

    def link_state(self) -> np.ndarray:
        """(5,) this tick's link: the newest state's age when the command went out (s), states
        received so far, of them with a bad CRC, the weight sent (0 when nothing was) and the
        states missed so far (gaps in their ``tick``)."""
        st = self.stats
        age = st.ages[-1] if st.ages else float("inf")
        weight = st.last.weight if st.last is not None else 0.0
        return np.array([min(age, 1e9), st.states, st.bad_crc, weight, st.drops])

    # ------------------------------------------------------------------ stopping
    def release(self, timeout_s: float = 1.0) -> None:
        """Ramp the weight to 0 holding the last safe command (≤ ``ramp_out_s`` + one tick),
        then stop publishing. Idempotent; the next :meth:`reset` arms again."""
        self._may_rearm = False  # a stop latches until the next reset
        self.guard.trip("stop")
        end = time.monotonic() + timeout_s
        while self.guard.phase == "ramp_out" and time.monotonic() < end:
            out = self.guard.hold()  # the tick that reaches weight 0 publishes it
            if out is not None:
                self._send(out)
            self._sleep_to_deadline()

    def close(self) -> None:
        """Release the arms and stop the state thread."""
        if self._closed:
            return
        self._closed = True
        try:
            self.release()
        finally:
            self._inbox.close()


__all__ = ["DdsRobot", "LinkStats", "RobotLinkError", "command_arrays"]
