"""``inspect-episode``: one episode (an MCAP file, or an episode of a converted dataset) in Rerun.

Entity layout (all 3D under ``world``, z up, metres):

- ``world/scene/<geom>``: static scene geometry (floor, table, door post, …).
- ``world/bodies/<body>``: a Transform3D per frame (the body's world pose); its geoms, the G1's
  visual meshes among them, are static children ``world/bodies/<body>/<geom>``.
- ``world/hands/<side>/target`` and ``…/actual``: the clutch's target and the true palm pose per
  frame (a point and an axis triad); ``…/target_trace`` and ``…/actual_trace``: their whole paths.
- ``world/forces/<side>``: the external force at the palm as an arrow (1 cm per N).
- ``plots/position|velocity|torque|target/<side>``: joint series (7 per arm, named after the
  joints); ``plots/tracking/<side>`` target–palm distance (cm, NaN while the arm is not engaged);
  ``plots/force/<side>`` |F| (N); ``plots/gripper/<side>`` the gripper command.
- ``events``: episode events, safety holds and log lines (TextLog).

Timelines: ``frame`` (tick index for a recording, frame index for a dataset episode) and
``time`` (seconds). Quaternions turn from MuJoCo wxyz into Rerun xyzw here, and only here.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from conversions.errors import ConversionError, RecordingError
from conversions.kinematics import (
    BodyPoses,
    GeomShape,
    SceneKinematics,
    scene_shapes,
    to_world,
    world_poses_from_tf,
    xyzw,
)
from teleop_data.contract import (
    ACTION,
    OBS_ENV,
    OBS_STATE,
    OBS_TASK,
    OBS_VR,
    PRIV_HAND_POSE,
    PRIV_WRENCH,
    TASKS,
)
from teleop_data.schemas import FRAME_TORSO

SIDES = ("left", "right")
FORCE_SCALE_M_PER_N = 0.01
APP_ID = "g1_teleop_inspect"
SIDE_COLORS = {"left": (40, 120, 230), "right": (235, 130, 20)}
COLORS = {
    "target": (255, 170, 0),
    "actual": (0, 160, 255),
    "force": (230, 40, 40),
}


@dataclass(frozen=True)
class InspectConfig:
    """``path``: an ``.mcap`` episode or a dataset folder; ``episode``: the dataset episode;
    ``save``: write this ``.rrd`` instead of spawning the viewer; ``meshes``: draw the visual
    meshes (else the collision primitives)."""

    path: Path
    episode: int = 0
    repo_id: str | None = None
    save: Path | None = None
    meshes: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "path", Path(self.path))
        if self.episode < 0:
            raise ValueError(f"InspectConfig.episode must be ≥ 0, got {self.episode}")
        if self.save is not None and Path(self.save).suffix != ".rrd":
            raise ValueError(f"InspectConfig.save must end in .rrd, got {self.save}")


@dataclass
class EpisodeView:
    """What the viewer draws, from either source. Torso-frame poses are packed like
    ``observation.vr`` (14); joint arrays (n, 14) in ARM_JOINTS order."""

    title: str
    task: str
    frame: np.ndarray  # (n,) int64
    time_s: np.ndarray  # (n,)
    bodies: BodyPoses
    torso_pos: np.ndarray  # (3,) world
    torso_quat: np.ndarray  # (4,) wxyz
    target: np.ndarray  # (n, 14) torso frame
    actual: np.ndarray  # (n, 14) torso frame
    q: np.ndarray  # (n, 14) rad
    qd: np.ndarray  # (n, 14) rad/s
    torque: np.ndarray  # (n, 14) N·m
    torque_label: str
    q_target: np.ndarray  # (n, 14) rad
    grippers: np.ndarray  # (n, 2)
    force: np.ndarray  # (n, 2, 3) world, N
    force_origin: np.ndarray  # (n, 2, 3) world, m
    engaged: np.ndarray  # (n, 2) bool: the arm's clutch is engaged (tracking is defined)
    events: list[tuple[float, int, str, str]] = field(default_factory=list)  # t, frame, lvl, text
    model: object = None  # mujoco.MjModel with the visual meshes

    @property
    def n(self) -> int:
        return int(self.frame.size)


# ----------------------------------------------------------------------------- sources
def _visual_model(task: str):
    from teleop_data.sim import TeleopSim

    return TeleopSim(task, visual=True).model


def view_from_mcap(path: Path) -> EpisodeView:
    """An :class:`EpisodeView` of a recorded episode: body poses from ``/tf``."""
    from conversions.recording import read_episode

    rec = read_episode(path, controller=False, tf=True, logs=True)
    info = rec.info
    if rec.tf is None:
        raise RecordingError(path, "no /tf messages: the bodies cannot be placed")
    if info.task not in TASKS:
        raise RecordingError(path, f"unknown task {info.task!r} in its episode metadata")
    tf = rec.tf
    try:
        poses = world_poses_from_tf(tf.children, tf.parents, tf.pos, tf.quat)
    except ValueError as e:
        raise RecordingError(path, str(e)) from e
    # Align /tf rows with the ticks (both keyed by tick index).
    t = rec.ticks
    common, ti, fi = np.intersect1d(t.tick, tf.tick, return_indices=True)
    dt = info.control_dt
    torso = poses.index(FRAME_TORSO)
    bodies = BodyPoses(poses.names, poses.pos[fi], poses.quat[fi])
    if rec.wrench is not None:
        _, wi, wj = np.intersect1d(common, rec.wrench.tick, return_indices=True)
        force = np.zeros((common.size, 2, 3))
        origin = np.full((common.size, 2, 3), np.nan)
        force[wi] = rec.wrench.wrench[wj].reshape(-1, 2, 6)[:, :, :3]
        origin[wi] = rec.wrench.point[wj]
    else:
        force = np.zeros((common.size, 2, 3))
        origin = np.full((common.size, 2, 3), np.nan)
    events = [
        (e.sim_time, e.tick, "info", f"{e.kind}" + (f": {e.detail}" if e.detail else ""))
        for e in rec.events
    ]
    events += [(x.sim_time, int(round(x.sim_time / dt)), x.level, x.text) for x in rec.logs]
    events.sort(key=lambda e: (e[0], e[1]))
    return EpisodeView(
        title=f"{path.name} ({info.task}, seed {info.seed}, {info.controller}, {info.outcome})",
        task=info.task,
        frame=common.astype(np.int64),
        time_s=common * dt,
        bodies=bodies,
        torso_pos=bodies.pos[0, torso].copy(),
        torso_quat=bodies.quat[0, torso].copy(),
        target=t.target[ti],
        actual=t.hand[ti],
        q=t.state[ti, :14],
        qd=t.state[ti, 14:],
        torque=t.tau[ti],
        torque_label="motor torque (mean over the tick)",
        q_target=t.q_command[ti],
        grippers=t.grippers[ti],
        force=force,
        force_origin=origin,
        engaged=t.engaged[ti],
        events=events,
        model=_visual_model(info.task),
    )


@dataclass(frozen=True)
class _DatasetEpisode:
    """One episode of a convert-sessions dataset: its columns as float arrays (n rows, in frame
    order) and what its provenance record and ``observation.task`` say."""

    columns: dict[str, np.ndarray]
    task: str
    seed: int | None  # from the provenance (None when absent)
    source: str  # the recording it came from ("?" when unknown)
    provenance: dict
    frame: np.ndarray  # (n,) int64
    time_s: np.ndarray  # (n,) s
    grippers: np.ndarray  # (n, 2) gripper commands (left, right)
    engaged: np.ndarray  # (n,) bool: the clutch flag (any arm engaged)


_DATASET_COLUMNS = (OBS_VR, OBS_STATE, OBS_TASK, OBS_ENV, ACTION, PRIV_WRENCH, PRIV_HAND_POSE)


def view_from_dataset(root: Path, episode: int, repo_id: str | None = None) -> EpisodeView:
    """An :class:`EpisodeView` of a dataset episode: body poses by forward kinematics."""
    ep = _read_dataset_episode(root, episode, repo_id)
    data = ep.columns
    kin = SceneKinematics(ep.task, ep.seed)
    bodies, palms = kin.poses(data[OBS_STATE], ep.grippers, data[OBS_ENV])
    wrench = data[PRIV_WRENCH].reshape(-1, 2, 6)
    action = data[ACTION]
    return EpisodeView(
        title=f"{root.name} episode {episode} ({ep.task}, seed {ep.seed}, {ep.source})",
        task=ep.task,
        frame=ep.frame,
        time_s=ep.time_s,
        bodies=bodies,
        torso_pos=kin.torso_pos,
        torso_quat=kin.torso_quat,
        target=data[OBS_VR],
        actual=data[PRIV_HAND_POSE],
        q=data[OBS_STATE][:, :14],
        qd=data[OBS_STATE][:, 14:],
        torque=action[:, 14:],
        torque_label="feed-forward torque (action)",
        q_target=action[:, :14],
        grippers=ep.grippers,
        force=wrench[:, :, :3],
        force_origin=palms,
        # The dataset keeps one clutch flag (any arm engaged): both arms show it.
        engaged=np.repeat(ep.engaged[:, None], 2, axis=1),
        events=_dataset_events(ep),
        model=kin.model,
    )


def _read_dataset_episode(root: Path, episode: int, repo_id: str | None) -> _DatasetEpisode:
    """Episode ``episode`` of the dataset at ``root`` (ConversionError when the folder is not a
    convert-sessions dataset, or has no such episode)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from conversions.dataset import load_provenance
    from conversions.lerobot_io import VIDEO_BACKEND

    info_path = root / "meta" / "info.json"
    if not info_path.is_file():
        raise ConversionError(f"{root}: not a LeRobot dataset (no meta/info.json)")
    info = json.loads(info_path.read_text())
    total = int(info.get("total_episodes", 0))
    if episode >= total:
        raise ConversionError(
            f"{root} has {total} episode(s) (0–{total - 1}); --episode {episode} is not one"
        )
    ds = LeRobotDataset(
        repo_id or f"local/{root.name}", root=root, episodes=[episode], video_backend=VIDEO_BACKEND
    )
    missing = [c for c in _DATASET_COLUMNS if c not in ds.features]
    if missing:
        raise ConversionError(f"{root}: no {', '.join(missing)}: not a convert-sessions dataset")
    hf = ds.hf_dataset.with_format("numpy")
    rows = np.flatnonzero(np.asarray(hf["episode_index"]) == episode)
    if rows.size == 0:
        raise ConversionError(f"{root}: episode {episode} has no frames")
    names = [*_DATASET_COLUMNS, "frame_index", "timestamp"]
    data = {c: np.asarray(hf[c], dtype=float)[rows] for c in names}
    prov = {r["episode_index"]: r for r in load_provenance(root)}.get(episode, {})
    n_tasks = len(TASKS)
    task_obs = data[OBS_TASK]  # (n, tasks + 2 grippers + clutch)
    return _DatasetEpisode(
        columns=data,
        task=prov.get("task") or TASKS[int(np.argmax(task_obs[0, :n_tasks]))],
        seed=prov.get("seed"),
        source=prov.get("source_file", "?"),
        provenance=prov,
        frame=data["frame_index"].astype(np.int64),
        time_s=data["timestamp"],
        grippers=task_obs[:, n_tasks : n_tasks + 2],
        engaged=task_obs[:, n_tasks + 2] > 0.5,
    )


def _dataset_events(ep: _DatasetEpisode) -> list[tuple[float, int, str, str]]:
    """(time s, frame, level, text) of the start, the clutch and gripper changes and the end,
    in time order (a dataset keeps no event stream: these are read off its columns)."""
    events = [(0.0, 0, "info", f"start: {ep.task}, seed {ep.seed}, from {ep.source}")]
    events += _flag_changes(ep, ep.engaged, "clutch engaged", "clutch released")
    for k, side in enumerate(SIDES):
        closed = ep.grippers[:, k] > 0.5
        events += _flag_changes(ep, closed, f"{side} gripper closes", f"{side} gripper opens")
    prov = ep.provenance
    end = f"end: outcome {prov.get('outcome', '?')}, success {prov.get('success', '?')}"
    events.append((float(ep.time_s[-1]), int(ep.frame[-1]), "info", end))
    events.sort(key=lambda e: (e[0], e[1]))
    return events


def _flag_changes(
    ep: _DatasetEpisode, flag: np.ndarray, on: str, off: str
) -> list[tuple[float, int, str, str]]:
    """An event at every frame where the (n,) bool ``flag`` changes: ``on`` or ``off``."""
    return [
        (float(ep.time_s[i]), int(ep.frame[i]), "info", on if flag[i] else off)
        for i in np.flatnonzero(np.diff(flag.astype(int)) != 0) + 1
    ]


# ----------------------------------------------------------------------------- logging
def _rgba8(rgba: np.ndarray) -> list[int]:
    return [int(round(255 * float(np.clip(c, 0, 1)))) for c in rgba]


def _log_shape(rec, rr, path: str, s: GeomShape) -> None:
    rec.log(path, rr.Transform3D(translation=s.pos, quaternion=xyzw(s.quat)), static=True)
    color = _rgba8(s.rgba)
    if s.kind == "mesh":
        shape = rr.Mesh3D(
            vertex_positions=s.vertices,
            triangle_indices=s.faces,
            vertex_normals=s.normals,
            albedo_factor=color,
        )
    elif s.kind in ("box", "plane"):
        half = list(s.size)
        if s.kind == "plane":  # MuJoCo planes: half sizes x, y (0: infinite); draw 2 m
            half = [s.size[0] or 2.0, s.size[1] or 2.0, 5e-4]
        shape = rr.Boxes3D(half_sizes=[half], colors=[color], fill_mode="solid")
    elif s.kind in ("sphere", "ellipsoid"):
        half = [s.size[0]] * 3 if s.kind == "sphere" else list(s.size)
        shape = rr.Ellipsoids3D(half_sizes=[half], colors=[color], fill_mode="solid")
    elif s.kind == "capsule":  # Rerun capsules run from the origin along +z
        r, h = float(s.size[0]), float(s.size[1])
        shape = rr.Capsules3D(lengths=[2 * h], radii=[r], translations=[[0, 0, -h]], colors=[color])
    else:  # cylinder, centred like MuJoCo's
        r, h = float(s.size[0]), float(s.size[1])
        shape = rr.Cylinders3D(lengths=[2 * h], radii=[r], colors=[color])
    rec.log(path, shape, static=True)


def tracking_cm(view: EpisodeView, arm: int) -> np.ndarray:
    """(n,) distance from arm ``arm``'s (0 left, 1 right) target to its palm, cm; NaN while
    that arm's clutch is not engaged, as in the tracking metric (a released arm holds still
    while its last target stays where the operator let go)."""
    sl = slice(7 * arm, 7 * arm + 3)
    err = 100 * np.linalg.norm(view.target[:, sl] - view.actual[:, sl], axis=1)
    return np.where(view.engaged[:, arm], err, np.nan)


def _series(
    rec, rr, path: str, values: np.ndarray, times: list, names: list[str], color=None
) -> None:
    """Scalar series at ``path``: one line per column of ``values`` (n, k), named."""
    style = rr.SeriesLines(names=names, colors=None if color is None else [color] * len(names))
    rec.log(path, style, static=True)
    v = np.asarray(values, dtype=float)
    v = v.reshape(len(v), -1)
    cols = rr.Scalars.columns(scalars=v.reshape(-1))
    if v.shape[1] > 1:
        cols = cols.partition([v.shape[1]] * v.shape[0])
    rec.send_columns(path, indexes=times, columns=cols)


def blueprint(view: EpisodeView):
    """The default layout: the 3D scene and the event log on the left, joint plots on the
    right; the side panels start collapsed, the time panel on the ``time`` timeline."""
    import rerun.blueprint as rrb

    eye = view.torso_pos + np.array([1.1, -0.9, 0.38])
    look = view.torso_pos + np.array([0.25, -0.05, -0.1])
    quiet = rrb.PlotLegend(visible=False)

    def plots(kind: str, name: str, legend=None):
        return rrb.TimeSeriesView(origin=f"plots/{kind}", name=name, plot_legend=legend)

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(
                    origin="world",
                    name=view.title,
                    eye_controls=rrb.EyeControls3D(
                        position=eye, look_target=look, eye_up=[0, 0, 1]
                    ),
                ),
                rrb.TextLogView(origin="events", name="events"),
                row_shares=[3, 1],
            ),
            rrb.Vertical(
                plots("position", "joint positions (rad)", quiet),
                plots("velocity", "joint velocities (rad/s)", quiet),
                plots("torque", f"{view.torque_label} (N·m)", quiet),
                rrb.Tabs(
                    plots("tracking", "tracking error (cm)"),
                    plots("force", "palm force (N)"),
                    plots("target", "joint targets (rad)", quiet),
                    plots("gripper", "gripper command"),
                ),
            ),
            column_shares=[3, 2],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline="time", state="expanded"),
    )


def log_view(
    rec,
    view: EpisodeView,
    meshes: bool = True,
    *,
    world: str = "world",
    plots: str = "plots",
    events: str = "events",
) -> None:
    """Log ``view`` into the Rerun recording stream ``rec``, under the entity roots ``world``,
    ``plots`` and ``events`` (other roots put several episodes into one recording)."""
    import rerun as rr

    rec.log(world, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    description = "description" if world == "world" else f"{events}/description"
    rec.log(description, rr.TextDocument(view.title), static=True)
    out = _ViewLogger(rec, rr, view, world, plots, events)
    out.scene(meshes)
    for k, side in enumerate(SIDES):
        out.hands(k, side)
        out.force(k, side)
        out.joint_plots(k, side)
    out.events()


@dataclass
class _ViewLogger:
    """Logs the parts of one :class:`EpisodeView` into the stream ``rec`` (``rr``: the rerun
    module), on the ``frame`` and ``time`` timelines, under the given entity roots."""

    rec: object
    rr: object
    view: EpisodeView
    world: str
    plots: str
    events_root: str
    times: list = field(init=False)

    def __post_init__(self) -> None:
        rr, v = self.rr, self.view
        self.times = [
            rr.TimeColumn("frame", sequence=v.frame),
            rr.TimeColumn("time", duration=v.time_s),
        ]

    def scene(self, meshes: bool) -> None:
        """The static geoms (visual meshes or collision primitives) and each body's pose."""
        rec, rr, view, world = self.rec, self.rr, self.view, self.world
        shapes = scene_shapes(view.model, meshes=meshes)
        for s in shapes:
            base = f"{world}/bodies/{s.body}" if s.body else f"{world}/scene"
            _log_shape(rec, rr, f"{base}/{s.name}", s)
        names = view.bodies.names
        for b in sorted({s.body for s in shapes if s.body} & set(names)):
            k = names.index(b)
            rec.send_columns(
                f"{world}/bodies/{b}",
                indexes=self.times,
                columns=rr.Transform3D.columns(
                    translation=view.bodies.pos[:, k], quaternion=xyzw(view.bodies.quat[:, k])
                ),
            )

    def hands(self, k: int, side: str) -> None:
        """Arm ``k``'s target and palm: a moving point with axes (hidden while not finite)
        and the whole path as a static line."""
        rec, rr, view = self.rec, self.rr, self.view
        sl = slice(7 * k, 7 * k + 7)
        for what, pose in (("target", view.target), ("actual", view.actual)):
            p, q = to_world(view.torso_pos, view.torso_quat, pose[:, sl][:, :3], pose[:, sl][:, 3:])
            base = f"{self.world}/hands/{side}/{what}"
            rec.log(base, rr.TransformAxes3D(axis_length=0.05), static=True)
            rec.log(
                base, rr.Points3D([[0, 0, 0]], colors=[COLORS[what]], radii=[0.008]), static=True
            )
            ok = np.isfinite(p).all(axis=1) & np.isfinite(q).all(axis=1)
            rec.send_columns(
                base,
                indexes=self.times,
                columns=rr.Transform3D.columns(
                    translation=np.where(ok[:, None], p, 0.0),
                    quaternion=np.where(ok[:, None], xyzw(q), [0.0, 0.0, 0.0, 1.0]),
                ),
            )
            rec.log(
                f"{self.world}/hands/{side}/{what}_trace",
                rr.LineStrips3D([p[ok]], colors=[COLORS[what]], radii=[0.002]),
                static=True,
            )

    def force(self, k: int, side: str) -> None:
        """The external force at arm ``k``'s palm as an arrow, FORCE_SCALE_M_PER_N m per N."""
        rec, rr, view = self.rec, self.rr, self.view
        path = f"{self.world}/forces/{side}"
        origin = view.force_origin[:, k]
        ok = np.isfinite(origin).all(axis=1)
        rec.log(path, rr.Arrows3D.from_fields(colors=[COLORS["force"]]), static=True)
        rec.send_columns(
            path,
            indexes=self.times,
            columns=rr.Arrows3D.columns(
                origins=np.where(ok[:, None], origin, 0.0),
                vectors=np.where(ok[:, None], view.force[:, k] * FORCE_SCALE_M_PER_N, 0.0),
            ).partition([1] * view.n),
        )

    def joint_plots(self, k: int, side: str) -> None:
        """Arm ``k``'s joint series (rad, rad/s, N·m), tracking error (cm), |F| (N), gripper."""
        from teleop_data.robot import ARM_JOINTS

        rec, rr, view, times = self.rec, self.rr, self.view, self.times
        sl = slice(7 * k, 7 * k + 7)
        joints = [
            f"{side} " + j.removeprefix(f"{side}_").removesuffix("_joint") for j in ARM_JOINTS[sl]
        ]
        root = self.plots
        _series(rec, rr, f"{root}/position/{side}", view.q[:, sl], times, joints)
        _series(rec, rr, f"{root}/velocity/{side}", view.qd[:, sl], times, joints)
        _series(rec, rr, f"{root}/torque/{side}", view.torque[:, sl], times, joints)
        _series(rec, rr, f"{root}/target/{side}", view.q_target[:, sl], times, joints)
        c = SIDE_COLORS[side]
        err = tracking_cm(view, k)
        _series(rec, rr, f"{root}/tracking/{side}", err, times, [f"{side} target − palm"], c)
        f_abs = np.linalg.norm(view.force[:, k], axis=1)
        _series(rec, rr, f"{root}/force/{side}", f_abs, times, [f"{side} |F|"], c)
        _series(
            rec, rr, f"{root}/gripper/{side}", view.grippers[:, k], times, [f"{side} gripper"], c
        )

    def events(self) -> None:
        """The episode's events and log lines as a TextLog, each at its own frame and time."""
        rr, evs = self.rr, self.view.events
        if not evs:
            return
        self.rec.send_columns(
            self.events_root,
            indexes=[
                rr.TimeColumn("frame", sequence=[e[1] for e in evs]),
                rr.TimeColumn("time", duration=[e[0] for e in evs]),
            ],
            columns=rr.TextLog.columns(text=[e[3] for e in evs], level=[e[2].upper() for e in evs]),
        )


def inspect_episode(config: InspectConfig) -> str:
    """Build the view of ``config.path`` and save it or spawn the viewer; returns a summary."""
    import rerun as rr

    path = config.path
    if path.is_dir():
        view = view_from_dataset(path, config.episode, config.repo_id)
    elif path.suffix == ".mcap":
        view = view_from_mcap(path)
    else:
        raise ConversionError(f"{path}: neither an .mcap episode file nor a dataset folder")
    rec = rr.RecordingStream(APP_ID, recording_id=f"{path.name}-{config.episode}")
    bp = blueprint(view)
    if config.save is not None:
        config.save.parent.mkdir(parents=True, exist_ok=True)
        rec.save(config.save, default_blueprint=bp)
    else:
        rec.spawn(default_blueprint=bp)
    log_view(rec, view, meshes=config.meshes)
    rec.flush()
    if config.save is not None:
        rec.disconnect()
        return f"wrote {config.save}: {view.title}, {view.n} frames"
    return f"sent {view.title}, {view.n} frames to the Rerun viewer"
