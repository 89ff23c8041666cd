"""The project's MuJoCo G1 served as a DDS node, as a G1 serves its arms (``sim-robot``).

A ``rt/arm_sdk`` command with a valid CRC is taken the moment it arrives (on the inbox thread:
decoded, checked, put in force) and drives every physics step from then on. Every period
(500 Hz by default, one physics step each) the robot blends the command in force with its own
arm controller by the weight ``w`` in ``motor_cmd[29].q`` and applies the PD of both at the arm
joints:

    τ = w (kp (q* − q) + kd (q̇* − q̇) + τ_ff) + (1 − w) (kp₀ (q₀ − q) − kd₀ q̇),

clipped to the torque limits, where ``kp``, ``kd``, ``q*``, ``q̇*``, ``τ_ff`` are the command's
and ``q₀`` the pose its own controller holds (the home pose, gains :class:`PDGains`'). It then
publishes ``rt/lowstate`` (tick in ms, arm q / dq / tau_est, CRC). A command with a bad CRC or
a non-finite field is ignored (counted); the last good one stays in force, as on a G1 nothing
releases the arms but the weight.

Sim only (:mod:`teleop_data.robot_dds.sim_topics`): the whole task scene is simulated (objects,
door, grippers); the grippers follow the newest ``sim/grippers`` closures and at
:data:`SCENE_RATE_HZ` the state also goes out as ``sim/scene`` (qpos, qvel), so the loop's
twin sees the objects move.
"""

from __future__ import annotations

import collections
import math
import threading
import time
from dataclasses import dataclass, field

import mujoco
import numpy as np

from teleop_data.robot import GRIPPER_OPEN_M, HOME_Q, TORQUE_LIMITS, PDGains
from teleop_data.robot_dds.codec import StateTemplate, decode_command
from teleop_data.robot_dds.idl import LowCmd_, LowState_
from teleop_data.robot_dds.joints import ARM_SLOTS, WEIGHT_SLOT
from teleop_data.robot_dds.sim_topics import (
    SIM_GRIPPERS_TOPIC,
    SIM_SCENE_TOPIC,
    SimGrippers_,
    SimScene_,
    always_valid,
    decode_grippers,
    encode_scene,
)
from teleop_data.robot_dds.transport import (
    ARM_SDK_TOPIC,
    LOWSTATE_TOPIC,
    DdsConfig,
    Inbox,
    RawWriter,
    Received,
    participant,
)
from teleop_data.sim import TeleopSim

MAX_CATCH_UP = 10
"""Periods (20 ms at 500 Hz) a late sim robot steps at once to keep to the wall clock."""
SCENE_RATE_HZ = 100.0
"""``sim/scene`` rate (with the state of that period): twice the loop's 50 Hz is enough, and
a fifth of the encoding work at 500 Hz."""


@dataclass(frozen=True)
class SimRobotConfig:
    """``task`` scene, ``rate_hz`` state rate (= physics rate), layout ``seed``."""

    task: str = "pick_place"
    rate_hz: float = 500.0
    seed: int = 0
    dds: DdsConfig = field(default_factory=DdsConfig)

    def __post_init__(self) -> None:
        r = self.rate_hz
        if isinstance(r, bool) or not isinstance(r, int | float) or not 50 <= r <= 2000:
            raise ValueError(f"SimRobotConfig.rate_hz must be in [50, 2000] Hz, got {r!r}")


@dataclass
class ArmCommand:
    """The arm part of one applied command: (14,) q, dq, tau, kp, kd, the weight; when it
    was made (the sample's source timestamp), put in force and first stepped (Unix ns, 0 not
    yet): one wall clock when both ends run on one machine."""

    q: np.ndarray
    dq: np.ndarray
    tau: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    weight: float
    source_ns: int = 0
    in_force_ns: int = 0
    stepped_ns: int = 0


class SimRobot:
    """The DDS node; :meth:`run` serves until ``stop`` is set. Fault hooks for tests:
    ``publishing`` (clear it: no states go out), ``corrupt_next`` (that many states go out
    with a wrong CRC), ``delay_s`` (each state is held this long before it goes out),
    ``drop_fraction`` (that share of states, drawn from ``drop_rng``, is not sent)."""

    def __init__(self, config: SimRobotConfig) -> None:
        self.config = config
        self.sim = TeleopSim(config.task)
        self.sim.model.opt.timestep = 1.0 / config.rate_hz
        self.sim.reset(config.seed)
        self.own_q = HOME_Q.copy()
        self.own_kp, self.own_kd = PDGains().arrays()
        self.command: ArmCommand | None = None
        self._stepped: ArmCommand | None = None  # the command of the last physics step
        self.applied: collections.deque[ArmCommand] = collections.deque(maxlen=100_000)
        self.rejected = 0
        self.lost_periods = 0  # periods not simulated (more than MAX_CATCH_UP late)
        self._scene_step = -(10**9)  # the step of the last sim/scene
        self.grippers = np.zeros(2)
        part = participant(config.dds)
        self._writer = RawWriter(part, LOWSTATE_TOPIC, LowState_)
        self._scene_writer = RawWriter(part, SIM_SCENE_TOPIC, SimScene_)
        self._template = StateTemplate.new()
        self._inbox = Inbox(part, ARM_SDK_TOPIC, LowCmd_, on_sample=self._take_command)
        self._grip_inbox = Inbox(part, SIM_GRIPPERS_TOPIC, SimGrippers_, check=always_valid)
        self.steps = 0
        self.publishing = threading.Event()
        self.publishing.set()
        self.corrupt_next = 0
        self.delay_s = 0.0
        self.drop_fraction = 0.0
        self.drop_rng = np.random.default_rng(config.seed)
        self.stop = threading.Event()

    def _take_command(self, got: Received) -> None:
        """Put a command in force as it arrives (the inbox thread); a bad one is counted."""
        m, crc_ok = decode_command(got.raw)
        s = ARM_SLOTS
        cmd = ArmCommand(m.q[s], m.dq[s], m.tau[s], m.kp[s], m.kd[s], float(m.q[WEIGHT_SLOT]))
        fields = (cmd.q, cmd.dq, cmd.tau, cmd.kp, cmd.kd, [cmd.weight])
        if not crc_ok or not all(np.isfinite(f).all() for f in fields):
            self.rejected += 1
            return
        cmd.weight = min(max(cmd.weight, 0.0), 1.0)
        cmd.source_ns, cmd.in_force_ns = got.source_ns, time.time_ns()
        self.command = cmd  # one assignment: the physics thread sees the old or the new one
        self.applied.append(cmd)

    def _take_grippers(self) -> None:
        got = self._grip_inbox.latest()
        if got is not None:
            try:
                self.grippers = decode_grippers(got.raw)
            except Exception:  # a foreign sample on the sim-only topic: keep the last closures
                self.rejected += 1

    def torque(self) -> np.ndarray:
        """(14,) N·m: the blended PD of the current command and the robot's own controller."""
        d, ix = self.sim.data, self.sim.index
        q, dq = d.qpos[ix.qpos], d.qvel[ix.dof]
        tau = self.own_kp * (self.own_q - q) - self.own_kd * dq
        c = self.command
        if c is not None and c.weight > 0.0:
            sdk = c.kp * (c.q - q) + c.kd * (c.dq - dq) + c.tau
            tau = c.weight * sdk + (1.0 - c.weight) * tau
        return np.clip(tau, -TORQUE_LIMITS, TORQUE_LIMITS)

    def step_once(self, publish: bool = True) -> None:
        """One period: PD of the command in force, one physics step, state out (unless
        ``publish`` is False: a period made up after a late wake-up)."""
        c = self.command
        if c is not None and c is not self._stepped:
            self._stepped = c
            c.stepped_ns = time.time_ns()
        self._take_grippers()
        m, d, ix = self.sim.model, self.sim.data, self.sim.index
        opening = GRIPPER_OPEN_M * (1.0 - self.grippers)
        d.ctrl[ix.fingers[:, 0]] = opening
        d.ctrl[ix.fingers[:, 1]] = opening
        tau = self.torque()
        # The scene's PD actuators pass τ through: their target follows q (force −kd₀ q̇,
        # cancelled in the feed-forward motor), so the joint sees exactly τ.
        d.act[ix.act_state] = d.qpos[ix.qpos]
        d.ctrl[ix.act_pd] = 0.0
        d.ctrl[ix.act_ff] = tau + self.sim.kd * d.qvel[ix.dof]
        mujoco.mj_step(m, d)
        self.steps += 1
        if publish:
            self._publish(tau)

    def _publish(self, tau: np.ndarray) -> None:
        if not self.publishing.is_set():
            return
        if self.drop_fraction and self.drop_rng.random() < self.drop_fraction:
            return
        d, ix = self.sim.data, self.sim.index
        tick_ms = int(round(1e3 * self.steps / self.config.rate_hz))
        raw = self._template.encode(tick_ms, ARM_SLOTS, d.qpos[ix.qpos], d.qvel[ix.dof], tau)
        if self.corrupt_next > 0:
            self.corrupt_next -= 1
            raw = raw[:-4] + bytes(b ^ 0xFF for b in raw[-4:])
        if self.delay_s > 0:
            time.sleep(self.delay_s)
        self._writer.write(raw)
        if self.steps - self._scene_step >= self.config.rate_hz / SCENE_RATE_HZ - 1e-9:
            self._scene_step = self.steps
            self._scene_writer.write(encode_scene(tick_ms, d.qpos, d.qvel))

    def run(self, duration_s: float | None = None) -> None:
        """Serve at ``rate_hz`` until :attr:`stop` is set (or ``duration_s`` passes). Physics
        keeps to the wall clock as a robot's does: after a late wake-up the periods missed are
        stepped at once and one state goes out after them (its ``tick`` jumps: the loop counts
        the states missed); more than ``MAX_CATCH_UP`` periods late, the rest are given up
        (counted in :attr:`lost_periods`: the simulated time then lags the wall clock)."""
        period = 1.0 / self.config.rate_hz
        t_end = math.inf if duration_s is None else time.monotonic() + duration_s
        deadline = time.monotonic()
        while not self.stop.is_set() and time.monotonic() < t_end:
            late = time.monotonic() - deadline
            n = 1 + int(late / period) if late > 0 else 1
            if n > MAX_CATCH_UP:
                self.lost_periods += n - MAX_CATCH_UP
                deadline += (n - MAX_CATCH_UP) * period
                n = MAX_CATCH_UP
            for k in range(n):
                self.step_once(publish=k == n - 1)
            deadline += n * period
            delay = deadline - time.monotonic()
            if delay > 0:
                time.sleep(delay)

    def close(self) -> None:
        self.stop.set()
        self._inbox.close()
        self._grip_inbox.close()

    def start_thread(self) -> threading.Thread:
        """Serve on a daemon thread (tests); :meth:`close` stops it."""
        t = threading.Thread(target=self.run, name="sim-robot", daemon=True)
        t.start()
        return t
