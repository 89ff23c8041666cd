"""Re-simulating a recorded episode from its initial state and recorded commands.

The simulation is deterministic, so feeding the recorded joint targets, feed-forward torques and
gripper commands to a scene rebuilt from the episode's metadata (task, seed, forces, gains) must
reproduce the recorded joint trajectory; the largest deviation says whether it does.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from recorders.reading import iter_messages, read_metadata
from recorders.viewer import ViewerMirror
from teleop_data.contract import Observation, pack_hand, pack_state
from teleop_data.forces import ForceConfig
from teleop_data.robot import ARM_JOINTS, CONTROL_DT, PDGains, model_hash
from teleop_data.schemas import METADATA_EPISODE, TOPIC_MUJOCO_STATE, TOPIC_TICK
from teleop_data.sim import TeleopSim

DEFAULT_TOLERANCE_RAD = 1e-6


class ReplayError(RuntimeError):
    """The file cannot be replayed; the message says why."""


@dataclass
class ReplayReport:
    """Replay of one episode. Deviations are max |replayed − recorded| (rad for joints)."""

    path: Path
    ticks: int  # ticks replayed
    recorded_ticks: int
    max_deviation_rad: float
    worst_joint: str
    worst_tick: int
    initial_state_deviation: float  # reset with the seed vs the recorded initial MujocoState
    max_state_deviation: float  # over the recorded MujocoState snapshots (nan if none)
    model_hash_ok: bool
    stopped_at_gap: int | None  # first missing tick index (a dropped tick), if any

    def ok(self, tolerance: float = DEFAULT_TOLERANCE_RAD) -> bool:
        return self.max_deviation_rad <= tolerance and self.model_hash_ok

    def describe(self, tolerance: float = DEFAULT_TOLERANCE_RAD) -> str:
        lines = [
            f"{self.path.name}: replayed {self.ticks}/{self.recorded_ticks} ticks",
            f"  max |q_replay − q_recorded| = {self.max_deviation_rad:.3e} rad "
            f"({self.worst_joint}, tick {self.worst_tick}); tolerance {tolerance:.1e} rad",
            f"  initial state vs seed reset: {self.initial_state_deviation:.3e}; "
            f"MujocoState snapshots: {self.max_state_deviation:.3e}",
        ]
        if not self.model_hash_ok:
            lines.append("  model hash differs from the recording (other MuJoCo or menagerie?)")
        if self.stopped_at_gap is not None:
            lines.append(f"  stopped at tick {self.stopped_at_gap}: dropped from the recording")
        lines.append("  OK" if self.ok(tolerance) else "  MISMATCH")
        return "\n".join(lines)


def build_scene(episode_meta: dict[str, str]):
    """The TeleopSim an episode was recorded with, from its ``episode`` metadata."""
    try:
        force = json.loads(episode_meta["force"])
        force["hold_s"] = tuple(force["hold_s"])
        gains = json.loads(episode_meta["gains"])
        return TeleopSim(
            episode_meta["task"],
            visual=episode_meta.get("visual") == "True",
            gains=PDGains(kp=tuple(gains["kp"]), kd=tuple(gains["kd"])),
            force=ForceConfig(**force),
        )
    except (KeyError, TypeError, json.JSONDecodeError) as e:
        raise ReplayError(f"the episode metadata lacks what a replay needs ({e!r})") from e


@dataclass
class _Loaded:
    """An episode ready to re-simulate: its scene at the recorded initial state, its ticks."""

    episode: dict[str, str]
    sim: object
    ticks: list  # teleop.v1.ControlTick, in recorded order
    states: dict[int, np.ndarray]  # MujocoState snapshots by ticks completed
    spec: int  # mjtState bits of the snapshots
    initial_state_deviation: float
    model_hash_ok: bool


def _load(path: Path) -> _Loaded:
    """Read ``path``, rebuild its scene, reset it with the seed and set the recorded initial
    MujocoState (ReplayError when the file cannot be replayed)."""
    path = Path(path)
    if path.name.endswith(".part"):
        raise ReplayError(f"{path.name} is unfinished: run recover-session on its folder first")
    try:
        meta = read_metadata(path)
    except Exception as e:
        raise ReplayError(f"cannot read {path} as a finished MCAP file: {e}") from e
    if METADATA_EPISODE not in meta:
        raise ReplayError(f"{path.name} has no '{METADATA_EPISODE}' metadata: not an episode")
    ep = meta[METADATA_EPISODE]
    sim = build_scene(ep)
    sim.reset(np.random.default_rng(int(ep["seed"])))  # as TeleopLoop.reset does
    m, d = sim.model, sim.data
    hash_ok = model_hash(m) == ep.get("model_hash")

    ticks, states = [], []
    for msg in iter_messages(path, topics=[TOPIC_TICK, TOPIC_MUJOCO_STATE]):
        (ticks if msg.topic == TOPIC_TICK else states).append(msg.message)
    initial = next((s for s in states if s.tick == 0), None)
    if initial is None:
        raise ReplayError(f"{path.name} has no initial MujocoState (tick 0)")
    spec = initial.spec
    now = np.empty(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d, now, spec)
    rec0 = np.array(initial.state)
    if rec0.shape != now.shape:
        raise ReplayError(
            f"recorded state has {rec0.size} values, this model's has {now.size}: "
            "the scene differs from the recording's"
        )
    init_dev = float(np.max(np.abs(now - rec0))) if now.size else 0.0
    mujoco.mj_setState(m, d, rec0, spec)
    mujoco.mj_forward(m, d)
    by_tick = {s.tick: np.array(s.state) for s in states}
    return _Loaded(ep, sim, ticks, by_tick, spec, init_dev, hash_ok)


def replay_expert_labels(path: Path, expert) -> tuple[np.ndarray, np.ndarray, float]:
    """What ``expert`` (a controller, or a spec for ``make_controller``) commands at every
    tick of ``path``, re-simulated from the file: the scene is reset to the recorded initial
    state and stepped with the recorded commands; before each tick the expert sees the
    re-simulated ``observation.state`` and ``environment_state`` with the recorded
    ``observation.vr``/``task`` (the operator's input), its arms active where the clutch was
    engaged and the tick was not held (commands are finite in a recording), and after it is
    told the executed ``q_command`` (``sync``) and the torque the motors applied
    (``observe_torque``, for ``ik_dob``), as the loop does; ``observation.effort`` is that
    torque of the previous tick.

    Returns the expert's joint targets (n, 14) rad and τ_ff (n, 14) N·m, and the largest
    |re-simulated − recorded| ``observation.state`` (the check that the states agree). Stops
    at the first missing tick."""
    from teleop_data.controllers import make_controller

    run = _load(path)
    sim = run.sim
    ctrl = make_controller(expert) if isinstance(expert, str) else expert
    ctrl.reset(sim.joint_state()[0])
    qs, taus = [], []
    state_dev = 0.0
    effort = np.zeros(14)  # the previous tick's mean motor torque, as re-simulated
    for i, t in enumerate(run.ticks):
        if t.tick != i:
            break
        q, qd = sim.joint_state()
        obs = Observation(
            vr=np.array(t.observation_vr),
            state=pack_state(q, qd),
            task=np.array(t.observation_task),
            hand=pack_hand(*sim.hand_poses()),
            environment_state=sim.environment_state(),
            effort=effort,
        )
        state_dev = max(state_dev, float(np.max(np.abs(obs.state - t.observation_state))))
        active = np.array(t.engaged, dtype=bool) & ~np.array(t.held, dtype=bool)
        q_e, tau_e = ctrl.act(obs, active)
        qs.append(np.array(q_e, dtype=float))
        taus.append(np.array(tau_e, dtype=float))
        q_cmd = np.array(t.q_command)
        ctrl.sync(q_cmd)
        effort = np.array(sim.step(q_cmd, np.array(t.tau_ff), np.array(t.grippers)).tau)
        observe_torque = getattr(ctrl, "observe_torque", None)  # ik_dob as the expert
        if observe_torque is not None:
            observe_torque(effort)
    return np.array(qs).reshape(-1, 14), np.array(taus).reshape(-1, 14), state_dev


def replay_episode(path: Path, *, viewer: bool = False, realtime: bool = False) -> ReplayReport:
    """Replay ``path`` (a finished ``.mcap``; recover a ``.part`` first) and compare."""
    path = Path(path)
    run = _load(path)
    ep, sim, ticks, by_tick, spec = run.episode, run.sim, run.ticks, run.states, run.spec
    m, d = sim.model, sim.data
    now = np.empty(mujoco.mj_stateSize(m, spec))
    init_dev, hash_ok = run.initial_state_deviation, run.model_hash_ok

    v = None
    if viewer:
        v = ViewerMirror(ep["task"], m).open()
    idx = sim.index.qpos
    max_dev, worst_j, worst_t = 0.0, 0, 0
    state_dev = float("nan")
    gap = None
    done = 0
    wall0 = time.monotonic()
    try:
        for i, t in enumerate(ticks):
            if t.tick != i:
                gap = i
                break
            sim.step(np.array(t.q_command), np.array(t.tau_ff), np.array(t.grippers))
            dev = np.abs(d.qpos[idx] - np.array(t.q))
            j = int(np.argmax(dev))
            if dev[j] > max_dev:
                max_dev, worst_j, worst_t = float(dev[j]), j, i
            done = i + 1
            snap = by_tick.get(done)
            if snap is not None and done > 0:
                mujoco.mj_getState(m, d, now, spec)
                sd = float(np.max(np.abs(now - snap)))
                state_dev = sd if np.isnan(state_dev) else max(state_dev, sd)
            if v is not None:
                v.show(d)
            if realtime or v is not None:
                delay = wall0 + done * CONTROL_DT - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
    finally:
        if v is not None:
            v.close()
    return ReplayReport(
        path=path,
        ticks=done,
        recorded_ticks=len(ticks),
        max_deviation_rad=max_dev,
        worst_joint=ARM_JOINTS[worst_j],
        worst_tick=worst_t,
        initial_state_deviation=init_dev,
        max_state_deviation=state_dev,
        model_hash_ok=hash_ok,
        stopped_at_gap=gap,
    )
