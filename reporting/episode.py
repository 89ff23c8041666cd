"""One paired episode under two (or more) controllers: the same task, seed and force profile,
traced tick by tick; its tracking-error time series as a PNG and both robots side by side in a
Rerun recording.

An episode depends only on its seed (layout, operator, force profile), so re-running a seed of
a saved evaluation reproduces that episode exactly; nothing per tick needs to be saved with the
evaluation.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from reporting.figures import _pyplot, _save
from teleop_data.episode_view import EpisodeView, log_view, tracking_cm
from teleop_data.evaluation import label_slug, quiet_safety_log, split_label
from teleop_data.forces import ForceConfig
from teleop_data.kinematics import BodyPoses
from teleop_data.operators import make_operator
from teleop_data.operators.overrides import operator_config
from teleop_data.robot import CONTROL_DT
from teleop_data.sim import TeleopSim

SIDE_BY_SIDE_M = 1.6
"""Lateral spacing (m, along world −y) of the robots in the side-by-side recording."""
APP_ID = "g1_teleop_paired_episode"


@dataclass
class TracedEpisode:
    """One episode under one controller: the viewer's data, and how it ended."""

    label: str
    seed: int
    force_n: float
    success: bool
    view: EpisodeView

    def tracking_cm(self) -> np.ndarray:
        """(n, 2) |target − palm| per hand, cm; NaN while that arm is not engaged."""
        return np.stack([tracking_cm(self.view, k) for k in (0, 1)], axis=1)


def trace_episode(
    controller: str,
    task: str,
    seed: int,
    force_n: float,
    operator: dict | None = None,
) -> TracedEpisode:
    """Run one episode of ``task`` with ``controller`` (a spec or ``LABEL=SPEC``), seed ``seed``
    and palm force ``force_n`` N, exactly as an ``evaluate`` cell runs it, recording every body's
    world pose and the loop's per-tick values (visual model: same physics, meshes for viewing)."""
    from teleop_data.controllers import make_controller
    from teleop_data.loop import TeleopLoop, TickRecord

    label, spec = split_label(controller)
    with quiet_safety_log():
        sim = TeleopSim(task, visual=True, force=ForceConfig(magnitude_n=float(force_n)))
        loop = TeleopLoop(
            sim, make_controller(spec), make_operator(task, operator_config(operator))
        )
        m, d, ix = sim.model, sim.data, sim.index
        rows: dict[str, list] = {k: [] for k in _ROW_KEYS}
        events: list[tuple[float, int, str, str]] = []

        def on_tick(r: TickRecord) -> None:
            n = len(rows["q"])
            rows["pos"].append(d.xpos[1:].copy())
            rows["quat"].append(d.xquat[1:].copy())
            rows["target"].append(_pack(r.target_pos, r.target_quat))
            rows["actual"].append(_pack(r.hand_pos, r.hand_quat))
            rows["q"].append(r.q)
            rows["qd"].append(r.qd)
            rows["tau"].append(r.tau)
            rows["q_command"].append(r.q_command)
            rows["grippers"].append(r.grippers)
            rows["force"].append(r.wrench.reshape(2, 6)[:, :3].copy())
            rows["origin"].append(d.site_xpos[ix.palm_sites].copy())
            rows["engaged"].append(r.engaged)
            events.extend((r.t, n, "info", e) for e in r.events)
            if r.held.any():
                events.append((r.t, n, "warn", f"safety hold: {', '.join(r.reasons)}"))

        status = loop.run_episode(int(seed), on_tick=on_tick)
    a = {k: np.asarray(v) for k, v in rows.items()}
    names = tuple(m.body(b).name for b in range(1, m.nbody))
    n = len(a["q"])
    view = EpisodeView(
        title=f"{label}: {task}, seed {seed}, {force_n:g} N, success {status.success}",
        task=task,
        frame=np.arange(n, dtype=np.int64),
        time_s=np.arange(n) * CONTROL_DT,
        bodies=BodyPoses(names, a["pos"], a["quat"]),
        torso_pos=d.xpos[ix.torso_body].copy(),
        torso_quat=d.xquat[ix.torso_body].copy(),
        target=a["target"],
        actual=a["actual"],
        q=a["q"],
        qd=a["qd"],
        torque=a["tau"],
        torque_label="motor torque (mean over the tick)",
        q_target=a["q_command"],
        grippers=a["grippers"],
        force=a["force"],
        force_origin=a["origin"],
        engaged=a["engaged"].astype(bool),
        events=events,
        model=m,
    )
    return TracedEpisode(label, int(seed), float(force_n), bool(status.success), view)


_ROW_KEYS = (
    "pos",
    "quat",
    "target",
    "actual",
    "q",
    "qd",
    "tau",
    "q_command",
    "grippers",
    "force",
    "origin",
    "engaged",
)


def _pack(pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """(2,3) + (2,4) → (14,) like ``observation.vr``."""
    return np.concatenate([pos[0], quat[0], pos[1], quat[1]])


def tracking_figure(episodes: list[TracedEpisode], out: Path, title: str | None = None) -> Path:
    """The tracking error of each engaged hand over time, one line per controller (solid: left
    hand, dashed: right), and the palm force magnitude below. Writes ``out`` (PNG)."""
    plt = _pyplot()
    fig, (ax, axf) = plt.subplots(
        2, 1, figsize=(9, 5), sharex=True, gridspec_kw={"height_ratios": [3, 1]}
    )
    for i, ep in enumerate(episodes):
        err = ep.tracking_cm()
        t = ep.view.time_s
        for k, style in ((0, "-"), (1, "--")):
            if np.isfinite(err[:, k]).any():
                mean = np.nanmean(err[:, k])
                ax.plot(
                    t,
                    err[:, k],
                    style,
                    color=f"C{i}",
                    lw=1.2,
                    label=f"{ep.label} {('left', 'right')[k]} (mean {mean:.2f} cm)",
                )
    first = episodes[0]
    for k, style in ((0, "-"), (1, "--")):
        f_abs = np.linalg.norm(first.view.force[:, k], axis=1)
        axf.plot(first.view.time_s, f_abs, style, c="k", label=("left", "right")[k])
    axf.legend(fontsize=7, loc="lower right")
    ax.set_ylabel("tracking error (cm)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    axf.set_ylabel("|F| (N)")
    axf.set_xlabel("time (s)")
    axf.grid(alpha=0.3)
    outcome = ", ".join(f"{e.label} {'succeeds' if e.success else 'fails'}" for e in episodes)
    fig.suptitle(
        title
        or f"{first.view.task}, seed {first.seed}, {first.force_n:g} N at each palm: {outcome}"
    )
    fig.tight_layout()
    return _save(fig, plt, out)


def save_side_by_side(episodes: list[TracedEpisode], path: Path, meshes: bool = True) -> Path:
    """A Rerun recording (``.rrd``) of the episodes side by side: robot ``i`` under
    ``world/<label>`` shifted by ``i ·`` :data:`SIDE_BY_SIDE_M` along −y, its plots under
    ``plots/<label>``; one tracking view overlays every controller's error."""
    import rerun as rr

    path = Path(path)
    if path.suffix != ".rrd":
        raise ValueError(f"save_side_by_side: the recording must end in .rrd, got {path}")
    first = episodes[0]
    rec = rr.RecordingStream(APP_ID, recording_id=f"{first.view.task}-{first.seed}")
    slugs = [label_slug(e.label) for e in episodes]
    path.parent.mkdir(parents=True, exist_ok=True)
    rec.save(path, default_blueprint=_blueprint(first, slugs))
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for i, (ep, slug) in enumerate(zip(episodes, slugs, strict=True)):
        root = f"world/{slug}"
        rec.log(root, rr.Transform3D(translation=[0.0, -SIDE_BY_SIDE_M * i, 0.0]), static=True)
        log_view(rec, ep.view, meshes=meshes, world=root, plots=f"plots/{slug}", events="events")
    rec.flush()
    rec.disconnect()
    return path


def _blueprint(first: TracedEpisode, slugs: list[str]):
    import rerun.blueprint as rrb

    n = len(slugs)
    eye = first.view.torso_pos + np.array([2.2, -0.5 * SIDE_BY_SIDE_M * (n - 1) - 1.2, 0.9])
    look = first.view.torso_pos + np.array([0.25, -0.5 * SIDE_BY_SIDE_M * (n - 1), -0.1])
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Spatial3DView(
                origin="world",
                name=" | ".join(slugs),
                eye_controls=rrb.EyeControls3D(position=eye, look_target=look, eye_up=[0, 0, 1]),
            ),
            rrb.Horizontal(
                rrb.TimeSeriesView(
                    origin="plots",
                    name="tracking error (cm)",
                    contents=[f"+ plots/{s}/tracking/**" for s in slugs],
                ),
                rrb.TimeSeriesView(
                    origin="plots",
                    name="palm force (N)",
                    contents=[f"+ plots/{slugs[0]}/force/**"],
                ),
                rrb.TextLogView(origin="events", name="events"),
            ),
            row_shares=[3, 2],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline="time", state="expanded"),
    )
