"""A recorded teleoperation session: the teleop loop, one MCAP file per episode, a manifest.

Per episode: reset with the episode's seed, open ``episode_NNNNNN.mcap.part`` (metadata, the
compiled model, the scene, the initial MuJoCo state), then every control tick goes to the
recorder's queue; episode controls (A save, B discard, X/Y marks) come from the input through
the loop; at the end the file is finished, renamed and entered in ``manifest.json``.

SIGINT/SIGTERM end the current episode cleanly (outcome ``interrupted``) and stop the session; a
second Ctrl-C aborts at once (the ``.part`` is recovered at the next start), except that the same
signal again within ``SIGNAL_REPEAT_S`` is taken as the same request. A thumbstick click (the
e-stop, :data:`teleop_data.loop.ESTOP_BUTTONS`) ends the episode the same way and stops.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import platform
import signal
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

import numpy as np

from recorders.episode_entry import EpisodeEntry, sha256_file, utc_now
from recorders.inputs import INPUTS, TERMINAL_KEYS, KeyButtons, TerminalKeys, make_input
from recorders.manifest import Manifest
from recorders.recorder import STATE_SPEC, Recorder, RecorderConfig, RecorderError
from recorders.recovery import recover_folder
from recorders.robots import RobotChoice
from recorders.status import StatusLine, human_bytes
from recorders.storage import (
    FolderLock,
    OutputDirError,
    episode_name,
    format_mib,
    free_bytes,
    prepare_output_dir,
)
from recorders.viewer import ViewerMirror, display_available
from teleop_data.contract import validate_task
from teleop_data.forces import ForceConfig
from teleop_data.robot import ARM_JOINTS, CONTROL_DT, PHYSICS_DT, PDGains, model_hash
from teleop_data.safety import SafetyConfig
from teleop_data.schemas import RECORDING_FORMAT, SCHEMA_PACKAGE, TOPIC_SCHEMAS
from teleop_data.schemas.summary import EpisodeSummary
from teleop_data.vr_input import ClutchConfig

if TYPE_CHECKING:  # imported lazily at run time: the loop loads MuJoCo
    from teleop_data.loop import TeleopLoop, TickRecord
    from teleop_data.sim import TeleopSim

SAFETY_LOGGER = "teleop_data.safety"
SIGNAL_REPEAT_S = 1.0
"""A second identical SIGINT/SIGTERM within this many seconds of the first is the same stop
request (a process group's signal plus its copy forwarded by ``uv run``), not an abort."""
INPUT_LOSS_S = 1.0
"""With a robot, an episode whose input delivers no frame for this long (s of control ticks: a
dead headset, a closed page) ends as interrupted ("input lost") and the arms are released (the
weight ramps to 0); in sim the arms just hold."""


class SessionError(RuntimeError):
    """The session cannot start or continue; the message says what to do."""


@dataclass(frozen=True)
class SessionConfig:
    """What ``record-session`` runs. ``force_n`` N (palm force magnitude; a tuple of levels:
    episode k runs at ``force_n[k % len(force_n)]``, each with the force profile that
    ``evaluate --force`` draws for that level and seed), ``min_free_mb`` MiB
    the output folder needs before starting, ``status_interval_s`` s between plain status lines
    (0: every tick), ``state_every_s`` s of sim time between MujocoState snapshots.
    ``input_options`` configure the input (webxr: :class:`recorders.webxr.WebXRConfig` fields).
    ``expert`` (a controller spec, e.g. ``ik_gravity``) records DAgger labels: its command for
    every tick's observation; ``beta`` is the probability that it, not ``controller``, drives
    an episode (drawn per episode, see :class:`teleop_data.loop.TeleopLoop`)."""

    task: str = "pick_place"
    episodes: int = 1
    out: Path = Path("recordings")
    controller: str = "ik"
    expert: str | None = None
    beta: float = 0.0
    input: str = "scripted"
    force_n: float | tuple[float, ...] = 0.0
    seed: int = 0
    realtime: bool = False
    viewer: bool = False
    min_free_mb: float = 200.0
    status_interval_s: float = 2.0
    state_every_s: float = 1.0
    recover: bool = True
    verbose: bool = False
    recorder: RecorderConfig = field(default_factory=RecorderConfig)
    input_options: dict = field(default_factory=dict)
    robot: RobotChoice = field(default_factory=RobotChoice)

    @property
    def forces(self) -> tuple[float, ...]:
        """The force levels (N), in the order episodes cycle through them."""
        return self.force_n if isinstance(self.force_n, tuple) else (self.force_n,)

    def episode_force(self, k: int) -> float:
        """The palm force level (N) of the session's episode ``k`` (0-based)."""
        return self.forces[k % len(self.forces)]

    def __post_init__(self) -> None:
        validate_task(self.task)
        if (
            isinstance(self.episodes, bool)
            or not isinstance(self.episodes, int)
            or self.episodes < 1
        ):
            raise ValueError(
                f"SessionConfig.episodes must be an integer ≥ 1, got {self.episodes!r}"
            )
        if self.input not in INPUTS:
            raise ValueError(
                f"SessionConfig.input: unknown input {self.input!r}; valid: {', '.join(INPUTS)}"
            )
        if not isinstance(self.input_options, dict):
            raise ValueError(
                f"SessionConfig.input_options must be a dict, got {type(self.input_options)!r}"
            )
        forces = self.force_n if isinstance(self.force_n, tuple | list) else (self.force_n,)
        if not forces:
            raise ValueError("SessionConfig.force_n must hold at least one force level (N)")
        for f in forces:
            if isinstance(f, bool) or not isinstance(f, int | float):
                raise ValueError(f"SessionConfig.force_n: {f!r} is not a force in N")
            if not (math.isfinite(f) and f >= 0):
                raise ValueError(f"SessionConfig.force_n must be a finite force ≥ 0 N, got {f!r}")
        forces = tuple(float(f) for f in forces)
        object.__setattr__(self, "force_n", forces[0] if len(forces) == 1 else forces)
        if self.expert is not None and (not isinstance(self.expert, str) or not self.expert):
            raise ValueError(
                f"SessionConfig.expert must be a controller spec such as 'ik_gravity', got "
                f"{self.expert!r}"
            )
        if isinstance(self.beta, bool) or not (
            isinstance(self.beta, int | float) and 0.0 <= self.beta <= 1.0
        ):
            raise ValueError(f"SessionConfig.beta must be in [0, 1], got {self.beta!r}")
        if self.beta > 0 and self.expert is None:
            raise ValueError(
                f"SessionConfig.beta {self.beta!r} mixes in the expert, but no expert is set: "
                "pass --expert SPEC (e.g. ik_gravity) or leave --beta at 0"
            )
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"SessionConfig.seed must be an integer ≥ 0, got {self.seed!r}")
        for name in ("min_free_mb", "status_interval_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"SessionConfig.{name} must be finite and ≥ 0, got {v!r}")
        if not (math.isfinite(self.state_every_s) and self.state_every_s > 0):
            raise ValueError(
                f"SessionConfig.state_every_s must be > 0 s, got {self.state_every_s!r}"
            )
        object.__setattr__(self, "out", Path(self.out))
        if not isinstance(self.robot, RobotChoice):
            raise ValueError(f"SessionConfig.robot must be a RobotChoice, got {self.robot!r}")
        if self.robot.is_robot and any(f != 0.0 for f in self.forces):
            raise ValueError(
                f"SessionConfig.force_n {self.force_n!r}: palm forces are simulated, a robot "
                "over DDS feels real ones: leave --force at 0 with --robot dds"
            )

    @property
    def paced(self) -> bool:
        """Whether ticks follow the wall clock (--realtime; always for a robot)."""
        return bool(self.realtime or self.robot.is_robot)


class RecordingController:
    """Wraps a controller to keep its raw command (before the safety layer) for the recording."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.name = inner.name
        self.last: tuple[np.ndarray, np.ndarray] | None = None

    def reset(self, q: np.ndarray) -> None:
        self.inner.reset(q)
        self.last = None

    def act(self, obs, active: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q, tau = self.inner.act(obs, active)
        self.last = (np.array(q, dtype=float), np.array(tau, dtype=float))
        return q, tau

    def sync(self, q_command: np.ndarray) -> None:
        self.inner.sync(q_command)

    def observe_torque(self, tau: np.ndarray) -> None:
        """Passes the applied torque on (controllers.TorqueObserving, e.g. ``ik_dob``)."""
        observe = getattr(self.inner, "observe_torque", None)
        if observe is not None:
            observe(tau)


@dataclass(frozen=True)
class EpisodeContext:
    """What every episode of a session shares: the output folder, the loop and its sim, the
    recording controller, the recorder, the session's and the per-session part of the
    episode's metadata records (``common``), and how the loop runs: ``realtime`` paces it to
    the wall clock, ``viewer`` mirrors it (or None), ``term`` reads the terminal's keys,
    ``on_tick(record)`` returns the input's (level, text) feedback lines (or None)."""

    out: Path
    loop: TeleopLoop
    sim: TeleopSim
    controller: RecordingController
    recorder: Recorder
    session_meta: dict[str, str]
    common: dict[str, str]
    realtime: bool
    viewer: ViewerMirror | None
    term: TerminalKeys
    on_tick: Callable[[TickRecord], Iterable[tuple[str, str]]] | None = None


@dataclass
class _EpisodeRun:
    """One episode's running counters (``wall0``: monotonic s at its start)."""

    k: int
    index: int
    seed: int
    started_at: str
    model_hash: str
    state_every: int  # ticks between MujocoState snapshots
    wall0: float
    ticks: int = 0
    success_seen: bool = False
    held_prev: bool = False
    stopped: str | None = None
    next_viewer_sync: float = 0.0
    silent_ticks: int = 0  # consecutive ticks without a controller frame


@dataclass
class SessionResult:
    """What a session did: the episodes it wrote, the ones recovered first, why it stopped."""

    episodes: list[EpisodeEntry] = field(default_factory=list)
    recovered: list[str] = field(default_factory=list)
    stopped_by: str | None = None  # "SIGINT", "SIGTERM", "low disk space", "e-stop (…)", None


def package_versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for dist in (
        "g1-teleop",
        "mujoco",
        "mink",
        "mcap",
        "protobuf",
        "foxglove-schemas-protobuf",
        "numpy",
    ):
        try:
            out[dist] = importlib_metadata.version(dist)
        except importlib_metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def _json(obj) -> str:
    return json.dumps(obj, sort_keys=True, default=str)


def session_metadata() -> dict[str, str]:
    """The ``session`` metadata record: format, versions, rates, joints, conventions."""
    return {
        "recording_format": RECORDING_FORMAT,
        "schema_package": SCHEMA_PACKAGE,
        "created_at": utc_now(),
        "recorder": "record-session",
        "platform": platform.platform(),
        "versions": _json(package_versions()),
        "rates": _json(
            {
                "control_hz": round(1.0 / CONTROL_DT),
                "physics_hz": round(1.0 / PHYSICS_DT),
                "control_dt": CONTROL_DT,
                "physics_dt": PHYSICS_DT,
                "substeps": round(CONTROL_DT / PHYSICS_DT),
            }
        ),
        "joint_names": _json(list(ARM_JOINTS)),
        "conventions": _json(
            {
                "units": "m, rad, N, N·m, s",
                "quaternion_in_vectors": "wxyz (MuJoCo)",
                "quaternion_in_messages": "named fields x, y, z, w",
                "frames": "world = MuJoCo world (z up); torso_link = robot torso (x forward, "
                "y left, z up); vr_origin = device reference space turned z-up",
                "joint_order": "teleop_data.robot.ARM_JOINTS (left arm, then right arm)",
                "arm_order": "[left, right]",
                "log_time": "the session's simulation clock: epoch ns of the session's "
                "start + sim time, episodes end to end (plays at simulated speed)",
                "publish_time": "wall clock when enqueued: epoch ns from a monotonic clock "
                "anchored at session start",
                "time_fields": "sim time and device time are in the messages (sim_time, "
                "device_time, timestamps)",
            }
        ),
        "topics": _json(TOPIC_SCHEMAS),
    }


class RecordSession:
    """Runs a :class:`SessionConfig`. Output lines go to ``stream`` (stderr by default)."""

    def __init__(self, config: SessionConfig, stream: TextIO | None = None) -> None:
        self.config = config
        self.status = StatusLine(stream, interval_s=config.status_interval_s)
        self._stop: str | None = None
        self._old_handlers: dict[int, object] = {}

    # ------------------------------------------------------------------ entry point
    def run(self) -> SessionResult:
        """Check the folder, recover leftovers, record the episodes. Raises OutputDirError,
        SessionError, RecorderError (and ValueError/NotImplementedError for bad choices)."""
        cfg = self.config
        out = prepare_output_dir(cfg.out, int(cfg.min_free_mb * 2**20))
        if cfg.viewer and not display_available():
            raise SessionError(
                "--viewer needs a display (DISPLAY and WAYLAND_DISPLAY are unset); run without "
                "--viewer, or under a desktop session or X forwarding"
            )
        binding = make_input(cfg.input, cfg.task, **cfg.input_options)  # bad options: ValueError
        result = SessionResult()
        recorder = Recorder(cfg.recorder)
        recorder.start()  # the writer process starts (~1 s) while the controller and scene build
        try:
            from teleop_data.controllers import make_controller

            # Unknown or unloadable controllers fail here, before anything is written.
            try:
                controller = RecordingController(make_controller(cfg.controller))
                expert = make_controller(cfg.expert) if cfg.expert is not None else None
            except (ValueError, NotImplementedError, FileNotFoundError) as e:
                raise SessionError(str(e)) from e
            with FolderLock(out):
                manifest = Manifest.load(out)
                manifest.reconcile()  # entries a kill cut off are rebuilt from the files
                for note in manifest.notes:
                    self.status.message(f"manifest: {note}")
                if cfg.recover:
                    for r in recover_folder(out, manifest):
                        self.status.message(r.describe())
                        result.recovered.append(r.output.name)
                self._install_signals()
                self._record(out, manifest, binding, controller, expert, recorder, result)
        finally:
            try:
                if binding.close is not None:
                    binding.close()
                recorder.close()
                self.status.close()
            finally:
                # After the shutdown, so that a repeated signal during it (uv run forwarding
                # SIGTERM to a group that got it too) is still the same request.
                self._restore_signals()
        result.stopped_by = self._stop
        return result

    @property
    def stop_request(self) -> str | None:
        """Why the session was asked to stop ("SIGINT", "SIGTERM", "low disk space"), if it was."""
        return self._stop

    # ------------------------------------------------------------------ signals
    def _install_signals(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return

        first: list[tuple[int, float]] = []  # (signal, monotonic s) of the first stop request

        def handler(signum, frame) -> None:
            now = time.monotonic()
            if self._stop is None:
                self._stop = signal.Signals(signum).name
                first.append((signum, now))
            elif first and first[0][0] == signum and now - first[0][1] < SIGNAL_REPEAT_S:
                # The same request again (uv run forwards SIGTERM to a group that got it too)
                return
            else:  # asked twice: stop now; the .part is recovered at the next start
                raise KeyboardInterrupt

        for s in (signal.SIGINT, signal.SIGTERM):
            self._old_handlers[s] = signal.signal(s, handler)

    def _restore_signals(self) -> None:
        for s, h in self._old_handlers.items():
            signal.signal(s, h)
        self._old_handlers.clear()

    # ------------------------------------------------------------------ the session
    def _record(
        self,
        out: Path,
        manifest: Manifest,
        binding,
        controller: RecordingController,
        expert,
        recorder: Recorder,
        result: SessionResult,
    ) -> None:
        cfg = self.config
        force = ForceConfig(magnitude_n=cfg.episode_force(0))
        gains = PDGains()
        sim = cfg.robot.make(cfg.task, gains, force)  # the MuJoCo sim, or a robot over DDS
        try:
            self._run_episodes(out, manifest, binding, controller, expert, recorder, result, sim)
        finally:
            sim.close()  # a robot: arms released (weight ramped to 0), its DDS link closed

    def _run_episodes(
        self, out, manifest, binding, controller, expert, recorder, result, sim
    ) -> None:
        """The loop on ``sim`` (built by :meth:`_record`) and the session's episodes."""
        from teleop_data.loop import TeleopLoop

        cfg = self.config
        force, gains = sim.force_config, sim.gains
        safety, clutch = SafetyConfig(), ClutchConfig()
        source = binding.source
        keys: KeyButtons | None = None
        if binding.human:
            keys = KeyButtons(source)
            source = keys
        loop = TeleopLoop(
            sim, controller, source, safety=safety, clutch=clutch, expert=expert, beta=cfg.beta
        )
        common = _episode_common(cfg, binding, sim, force, gains, safety, clutch)
        session_meta = session_metadata()
        viewer = self._open_viewer(sim) if cfg.viewer else None
        level = logging.getLogger(SAFETY_LOGGER).level
        if not cfg.verbose:  # the safety layer warns on every hold: the recording keeps them
            logging.getLogger(SAFETY_LOGGER).setLevel(logging.ERROR)
        term = TerminalKeys(
            lambda ch: keys.press(TERMINAL_KEYS[ch]) if ch in TERMINAL_KEYS else None
        )
        ctx = EpisodeContext(
            out=out,
            loop=loop,
            sim=sim,
            controller=controller,
            recorder=recorder,
            session_meta=session_meta,
            common=common,
            realtime=bool(cfg.paced or binding.human),
            viewer=viewer,
            term=term,
            on_tick=binding.on_tick,
        )
        try:
            if keys is not None:
                term.__enter__()
                self.status.message("keys: s save, d discard, y mark success, n mark fail")
            for k in range(cfg.episodes):
                if self._stop is not None:
                    break
                index = manifest.next_index()
                entry = self._episode(ctx, k, index)
                manifest.upsert(entry)
                manifest.save()
                result.episodes.append(entry)
                self.status.message(f"episode {k + 1}/{cfg.episodes} → {_describe(entry)}")
        finally:
            term.__exit__(None, None, None)
            logging.getLogger(SAFETY_LOGGER).setLevel(level)
            if viewer is not None:
                viewer.close()

    def _open_viewer(self, sim) -> ViewerMirror:
        try:
            return ViewerMirror(self.config.task, sim.model).open()
        except Exception as e:
            raise SessionError(
                f"--viewer: cannot open MuJoCo's viewer ({e}); run without it"
            ) from e

    def _episode(self, ctx: EpisodeContext, k: int, index: int) -> EpisodeEntry:
        """Record episode ``k`` of the session (file number ``index``): begin, tick until the
        operator, the task's time limit or a stop ends it, finish and describe it."""
        run = self._begin_episode(ctx, k, index)
        while True:
            if self._stop is not None:
                run.stopped = self._stop
                break
            rec = ctx.loop.tick()
            # The raw command (before safety) of whoever drove: the expert's is its label.
            raw = ctx.controller.last
            if ctx.loop.expert_drives:
                raw = (rec.expert_q_command, rec.expert_tau_ff)
            # Paced to the wall clock a full queue drops (counted); unpaced the loop waits.
            ctx.recorder.tick(rec, raw, wait=not ctx.realtime)
            run.ticks += 1
            self._record_tick_side_channels(ctx, run, rec)
            if ctx.loop.status.estop is not None:  # a thumbstick click: stop, arms out
                run.stopped = self._stop = f"e-stop ({ctx.loop.status.estop})"
                break
            if self._input_lost(run, rec):
                run.stopped = "input lost"
                break
            if run.ticks % 50 == 0 and not self._disk_ok(ctx):
                run.stopped = self._stop
                break
            now = time.monotonic()
            self._show_status(ctx, run, now)
            ctx.term.poll()
            if ctx.viewer is not None and now >= run.next_viewer_sync:
                ctx.viewer.show(ctx.sim.data)
                run.next_viewer_sync = now + 1 / 60
            if ctx.realtime:
                _pace(run.wall0, ctx.sim.t)
            if ctx.loop.done:
                break
        ctx.sim.release()  # a robot: the weight ramps to 0 before the file is finished
        return self._finish_episode(ctx, run)

    def _input_lost(self, run: _EpisodeRun, rec) -> bool:
        """Whether a robot's input has been silent for :data:`INPUT_LOSS_S` (never in sim)."""
        if not self.config.robot.is_robot:
            return False
        run.silent_ticks = 0 if rec.frames else run.silent_ticks + 1

        return run.silent_ticks * CONTROL_DT >= INPUT_LOSS_S - 1e-9

    def _begin_episode(self, ctx: EpisodeContext, k: int, index: int) -> _EpisodeRun:
        """Reset the loop with the episode's seed and open its file (metadata, model, state)."""
        cfg = self.config
        seed = cfg.seed + k
        started_at = utc_now()
        force = ForceConfig(magnitude_n=cfg.episode_force(k))  # evaluate's draw at this level
        ctx.sim.force_config = force
        layout = ctx.loop.reset(seed)
        mhash = model_hash(ctx.sim.model)  # after the reset: tasks may change the model
        part = ctx.out / (episode_name(index) + ".part")
        episode_meta = {
            "index": str(index),
            "seed": str(seed),
            "model_hash": mhash,
            "layout": _json(layout),
            "dynamics": _json(ctx.sim.dynamics()),  # privileged.dynamics by name (recorded)
            "started_at": started_at,
            **ctx.common,
            "force": _json(dataclasses.asdict(force)),
        }
        if ctx.loop.expert is not None:  # who drove this episode (drawn with probability β)
            episode_meta["driver"] = "expert" if ctx.loop.expert_drives else "controller"
        sim, recorder = ctx.sim, ctx.recorder
        recorder.begin_episode(
            part,
            index,
            sim.model,
            sim.data,
            cfg.controller,
            ctx.session_meta,
            episode_meta,
            sim.t,
            labels=ctx.loop.expert is not None,
            link=cfg.robot.is_robot,
        )
        recorder.event("start", sim.t, detail=f"seed {seed}; input {ctx.common['input']}")
        recorder.log("info", f"episode {index}: {cfg.task}, seed {seed}, {cfg.controller}", sim.t)
        return _EpisodeRun(
            k=k,
            index=index,
            seed=seed,
            started_at=started_at,
            model_hash=mhash,
            state_every=max(1, round(cfg.state_every_s / CONTROL_DT)),
            wall0=time.monotonic(),
        )

    def _record_tick_side_channels(self, ctx: EpisodeContext, run: _EpisodeRun, rec) -> None:
        """Everything a tick adds beside itself: the input's feedback, the operator's events,
        the first detected success, safety holds as they start and end, state snapshots."""
        recorder, tick = ctx.recorder, run.ticks - 1
        if ctx.on_tick is not None:  # the input's feedback (webxr: haptics, status, latency)
            for level, text in ctx.on_tick(rec):
                recorder.log(level, text, rec.t)
        for e in rec.events:
            recorder.event(e, rec.t, source="operator", tick=tick)
        if rec.success and not run.success_seen:
            run.success_seen = True
            recorder.event("success_detected", rec.t, source="detector", tick=tick)
        held = bool(rec.held[0] or rec.held[1])
        if held != run.held_prev:
            text = ("hold: " + "; ".join(rec.reasons)) if held else "hold released"
            recorder.log("warning" if held else "info", text, rec.t)
            run.held_prev = held
        if run.ticks % run.state_every == 0:
            recorder.state(ctx.sim.t)

    def _disk_ok(self, ctx: EpisodeContext) -> bool:
        """Check the writer, and stop the session (False) when the disk is nearly full."""
        ctx.recorder.check()
        free_floor = int(self.config.min_free_mb * 2**20) // 4
        if free_bytes(ctx.out) >= free_floor:
            return True

        self._stop = "low disk space"
        self.status.message(f"stopping: less than {format_mib(free_floor)} free in {ctx.out}")
        return False

    def _show_status(self, ctx: EpisodeContext, run: _EpisodeRun, now: float) -> None:
        if not self.status.due():
            return
        h = ctx.recorder.health()
        t = ctx.sim.t
        self.status.update(
            f"episode {run.k + 1}/{self.config.episodes} #{run.index:06d}  t={t:6.2f} s  "
            f"ticks {run.ticks}  {t / max(now - run.wall0, 1e-9):5.1f}× real time  "
            f"queue {h['depth']}/{h['capacity']}  drops {h['episode_dropped']}  "
            f"written {human_bytes(h['bytes'])}"
        )

    def _finish_episode(self, ctx: EpisodeContext, run: _EpisodeRun) -> EpisodeEntry:
        """The closing events and summary; the file finished and entered as a manifest entry."""
        cfg, sim, recorder = self.config, ctx.sim, ctx.recorder
        st = ctx.loop.status
        if run.stopped is not None:
            outcome = "interrupted"
            recorder.event("interrupted", sim.t, detail=run.stopped)
        elif st.outcome is not None:
            outcome = st.outcome
        else:
            outcome = "timeout"
            recorder.event("timeout", sim.t, detail=f"max_duration_s {sim.task.max_duration_s}")
        recorder.event("end", sim.t, detail=outcome)
        wall = time.monotonic() - run.wall0
        h = recorder.health()
        summary = EpisodeSummary(
            outcome=outcome,
            marked=st.marked,
            success=bool(st.success),
            ticks=run.ticks,
            duration_s=float(sim.t),
            dropped_ticks=int(h["episode_dropped"]),
            dropped_session=int(h["dropped"]),
            events=tuple((t, e) for t, e in st.events),
            wall_s=wall,
            recovered=False,
            stopped_by=run.stopped or "",
        )
        res = recorder.end_episode(summary.to_metadata())
        path = Path(res["path"])
        return EpisodeEntry(
            file=path.name,
            index=run.index,
            task=cfg.task,
            seed=run.seed,
            controller=cfg.controller,
            input=ctx.common["input"],
            force_n=cfg.episode_force(run.k),
            outcome=outcome,
            marked=st.marked,
            success=bool(st.success),
            duration_s=round(float(sim.t), 6),
            ticks=run.ticks,
            messages=int(res["messages"]),
            drops=h["episode_dropped"],
            recovered=False,
            bytes=int(res["bytes"]),
            sha256=sha256_file(path),
            model_hash=run.model_hash,
            started_at=run.started_at,
            wall_s=round(wall, 3),
        )


def _episode_common(config: SessionConfig, binding, sim, force, gains, safety, clutch) -> dict:
    """The part of every episode's ``episode`` metadata record that the session fixes: task,
    controller (and expert), input, the force, PD, safety and clutch settings, the task's
    limits."""
    common = {
        "task": config.task,
        "controller": config.controller,
        "input": binding.name,
        "input_config": _json(binding.config),
        "force": _json(dataclasses.asdict(force)),
        "gains": _json(dataclasses.asdict(gains)),
        "safety": _json(dataclasses.asdict(safety)),
        "clutch": _json(dataclasses.asdict(clutch)),
        "visual": "False",  # the viewer shows a mirror; the physics model is recorded
        "realtime": str(bool(config.paced or binding.human)),
        "max_duration_s": repr(sim.task.max_duration_s),
        "success_hold_ticks": str(sim.task.success_hold_ticks),
        "state_spec": str(STATE_SPEC),
    }
    common.update(config.robot.metadata())
    if config.expert is not None:  # DAgger labels: which expert, how often it drives
        common["expert"] = config.expert
        common["beta"] = repr(float(config.beta))
    return common


def _describe(entry: EpisodeEntry) -> str:
    """One line about a finished episode."""
    return (
        f"{entry.file}: {entry.outcome}"
        + (f", marked {entry.marked}" if entry.marked else "")
        + f", success {entry.success}, {entry.duration_s:.2f} s, "
        f"{entry.ticks} ticks, {entry.messages} messages, "
        f"{human_bytes(entry.bytes)}, {entry.drops} dropped, {entry.wall_s:.2f} s wall"
    )


def _pace(wall0: float, sim_t: float) -> None:
    """Sleep until the wall clock (monotonic s since ``wall0``) catches up with ``sim_t`` s."""
    delay = wall0 + sim_t - time.monotonic()
    if delay > 0:
        time.sleep(delay)


__all__ = [
    "OutputDirError",
    "RecordSession",
    "RecorderError",
    "SessionConfig",
    "SessionError",
    "SessionResult",
]
