"""``inspect-episode``: one episode (an MCAP file, or an episode of a converted dataset) in Rerun.

This module reads the two sources into a :class:`teleop_data.episode_view.EpisodeView` (a
recording: body poses from ``/tf``; a dataset episode: forward kinematics of its joint
positions) and logs it through :mod:`teleop_data.episode_view`, which holds the entity layout.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from conversions.errors import ConversionError, RecordingError
from conversions.lerobot_io import VIDEO_BACKEND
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
from teleop_data.episode_view import SIDES, EpisodeView, blueprint, log_view
from teleop_data.kinematics import BodyPoses, SceneKinematics, world_poses_from_tf
from teleop_data.schemas import FRAME_TORSO
from teleop_data.sim import scene_model

APP_ID = "g1_teleop_inspect"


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


# ----------------------------------------------------------------------------- sources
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
        model=scene_model(info.task, visual=True),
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
