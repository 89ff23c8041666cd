"""One episode in Rerun: what the viewer draws (:class:`EpisodeView`) and how it is logged
(:func:`log_view`, :func:`blueprint`). ``inspect-episode`` (``conversions.rerun_view``: an MCAP
file or a dataset episode) and ``report episode`` (``reporting.episode``: paired episodes side
by side) both log through it.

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

from dataclasses import dataclass, field

import numpy as np

from teleop_data.kinematics import BodyPoses, GeomShape, scene_shapes, to_world
from teleop_data.robot import ARM_JOINTS
from teleop_data.transforms import xyzw_batch

SIDES = ("left", "right")
FORCE_SCALE_M_PER_N = 0.01
SIDE_COLORS = {"left": (40, 120, 230), "right": (235, 130, 20)}
COLORS = {
    "target": (255, 170, 0),
    "actual": (0, 160, 255),
    "force": (230, 40, 40),
}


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


# ----------------------------------------------------------------------------- logging
def _rgba8(rgba: np.ndarray) -> list[int]:
    return [int(round(255 * float(np.clip(c, 0, 1)))) for c in rgba]


def _log_shape(rec, rr, path: str, s: GeomShape) -> None:
    rec.log(path, rr.Transform3D(translation=s.pos, quaternion=xyzw_batch(s.quat)), static=True)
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
                    translation=view.bodies.pos[:, k], quaternion=xyzw_batch(view.bodies.quat[:, k])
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
                    quaternion=np.where(ok[:, None], xyzw_batch(q), [0.0, 0.0, 0.0, 1.0]),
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
