"""Packed ticks and episode items → protobuf messages (runs in the writer process).

Quaternions arrive as MuJoCo wxyz and leave as named fields: this module is that boundary for
every message the recorder writes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
from foxglove_schemas_protobuf.CylinderPrimitive_pb2 import CylinderPrimitive
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.SpherePrimitive_pb2 import SpherePrimitive

from recorders import wire
from recorders.packing import H, TickLayout, UnpackedTick, button_names, frame_hand
from teleop_data.schemas import (
    FRAME_TORSO,
    FRAME_VR,
    TOPIC_COMMAND,
    TOPIC_CONTROLLER_INPUT,
    TOPIC_IK_TARGET,
    TOPIC_SAFETY,
    TOPIC_TF,
    TOPIC_TICK,
    TOPIC_VR_CONTROLLER,
    TOPIC_WRENCH,
    v1,
)
from teleop_data.schemas.tick import CONTROL_TICK, TickSchema
from teleop_data.schemas.tick import message_class as tick_message_class
from teleop_data.transforms import (
    quat_left_matrix,
    quat_to_mat,
    yup_to_zup_position,
    yup_to_zup_quat,
)

EVENT_TYPES: dict[str, int] = {
    "start": v1.EpisodeEvent.START,
    "save": v1.EpisodeEvent.SAVE,
    "discard": v1.EpisodeEvent.DISCARD,
    "mark_success": v1.EpisodeEvent.MARK_SUCCESS,
    "mark_fail": v1.EpisodeEvent.MARK_FAIL,
    "success_detected": v1.EpisodeEvent.SUCCESS_DETECTED,
    "timeout": v1.EpisodeEvent.TIMEOUT,
    "interrupted": v1.EpisodeEvent.INTERRUPTED,
    "recovered": v1.EpisodeEvent.RECOVERED,
    "end": v1.EpisodeEvent.END,
}
"""Event names used across the recorder (and in the manifest) → EpisodeEvent.Type."""

LOG_LEVELS: dict[str, int] = {
    "debug": Log.DEBUG,
    "info": Log.INFO,
    "warning": Log.WARNING,
    "error": Log.ERROR,
}

# MuJoCo geom types (mjtGeom) that Foxglove primitives can draw.
GEOM_PLANE, GEOM_SPHERE, GEOM_CAPSULE, GEOM_ELLIPSOID, GEOM_CYLINDER, GEOM_BOX = 0, 2, 3, 4, 5, 6


def ns(t: float) -> int:
    """Seconds → integer nanoseconds (MCAP times, protobuf Timestamps)."""
    return int(round(t * 1e9))


def _stamp(msg_ts, t_ns: int) -> None:
    msg_ts.seconds, msg_ts.nanos = divmod(t_ns, 1_000_000_000)


def _vec(msg, v: Sequence[float]) -> None:
    msg.x, msg.y, msg.z = float(v[0]), float(v[1]), float(v[2])


def _quat(msg, wxyz: Sequence[float]) -> None:
    msg.w, msg.x, msg.y, msg.z = float(wxyz[0]), float(wxyz[1]), float(wxyz[2]), float(wxyz[3])


def timestamp_field(field_number: int, t_ns: int) -> bytes:
    """Wire bytes of a ``google.protobuf.Timestamp`` field ``field_number`` at ``t_ns`` ≥ 0."""
    return wire.timestamp(wire.varint(field_number << 3 | wire.WT_LEN), t_ns)


class FrameTransformsEncoder:
    """``foxglove.FrameTransforms`` for a fixed list of (parent, child) frames, straight to wire
    bytes: the frame ids are prepared once, the 7 doubles of every transform go through one
    :class:`~recorders.wire.PoseRecords` template (translation is field 4, rotation field 5)."""

    def __init__(self, frames: Sequence[tuple[str, str]]) -> None:
        d = FrameTransform.DESCRIPTOR
        self.frames = tuple(frames)
        self._k_transforms = wire.key(FrameTransforms.DESCRIPTOR, "transforms", "repeated_message")
        self._k_ts = wire.key(d, "timestamp", "message")
        k_parent = wire.key(d, "parent_frame_id", "string")
        k_child = wire.key(d, "child_frame_id", "string")
        self._ids = [
            wire.delimited(k_parent, p.encode()) + wire.delimited(k_child, c.encode())
            for p, c in self.frames
        ]
        self._poses = wire.PoseRecords(
            len(self.frames),
            wire.key(d, "translation", "message"),
            wire.key(d, "rotation", "message"),
        )
        self._heads: dict[int, list[bytes]] = {}

    def encode(self, t_ns: int, pos: np.ndarray, quat_wxyz: np.ndarray) -> bytes:
        """Serialized FrameTransforms: transform i = frames[i] at ``pos[i]`` (3) and
        ``quat_wxyz[i]`` (4), all stamped ``t_ns``."""
        poses = self._poses
        poses.fill(pos, quat_wxyz)
        ts = wire.timestamp(self._k_ts, t_ns)
        heads = self._heads.get(len(ts))
        if heads is None:  # the body length depends on the timestamp's varints only
            size = len(ts) + poses.SIZE
            heads = [self._k_transforms + wire.varint(size + len(ids)) for ids in self._ids]
            self._heads[len(ts)] = heads
        parts = []
        for i, ids in enumerate(self._ids):
            parts += (heads[i], ts, ids, poses.record(i))
        return b"".join(parts)


@dataclass(frozen=True)
class EpisodeSpec:
    """What the writer needs to know about an episode's scene to decode its ticks."""

    episode: int
    controller: str
    bodies: tuple[str, ...]  # /tf bodies, in the order of the packed body poses
    parents: tuple[str, ...]  # FRAME_WORLD or FRAME_TORSO for each body
    palms: tuple[str, str]  # palm site names (left, right)
    schema: TickSchema = CONTROL_TICK  # the ControlTick table the ticks are packed in

    @property
    def layout(self) -> TickLayout:
        return TickLayout(len(self.bodies), self.schema)


# How each ControlTick field is written (see TickEncoder._tick_plan).
OP_DOUBLE, OP_VARINT, OP_BOOL, OP_CONST, OP_DOUBLES, OP_OPTIONAL, OP_BOOLS, OP_POSES = range(8)
_SCALAR_OPS = {"double": OP_DOUBLE, "uint64": OP_VARINT, "uint32": OP_VARINT, "bool": OP_BOOL}
_COMMAND_PACKED = (
    ("q_command", "q_command"),
    ("tau_ff_command", "tau_ff"),
    ("grippers", "grippers"),
)
_COMMAND_RAW = (("q_target", "q_raw"), ("tau_ff", "tau_raw"))


class TickEncoder:
    """Turns one packed tick into the (topic, publish_time ns, serialized message) triples of
    that tick. :meth:`encode` writes wire bytes directly (:mod:`recorders.wire`); :meth:`messages`
    builds the same messages through the protobuf API, slower, as the reference it is tested
    against."""

    def __init__(self, spec: EpisodeSpec) -> None:
        self.spec = spec
        self.layout = spec.layout
        names = spec.bodies
        if FRAME_TORSO not in names:
            raise ValueError(f"the /tf bodies must include {FRAME_TORSO!r}, got {names}")
        self._torso = names.index(FRAME_TORSO)
        self._under_idx = np.flatnonzero([p == FRAME_TORSO for p in spec.parents])
        self._rel_pos = np.zeros((len(names) + 2, 3))
        self._rel_quat = np.zeros((len(names) + 2, 4))
        self._offsets = dict(self.layout.offsets)
        self.tf = FrameTransformsEncoder(
            list(zip(spec.parents, spec.bodies, strict=True))
            + [(FRAME_TORSO, palm) for palm in spec.palms]
        )
        self._init_wire()

    def _f(self, vec: np.ndarray, name: str) -> np.ndarray:
        a, b = self._offsets[name]
        return vec[a:b]

    # ------------------------------------------------------------------ wire encoding
    def _init_wire(self) -> None:
        k = wire.key
        self.tick_class = tick_message_class(self.spec.schema)
        ct, cm, wr = self.tick_class.DESCRIPTOR, v1.Command.DESCRIPTOR, v1.Wrench.DESCRIPTOR
        pw, ci, hs = (
            v1.PalmWrench.DESCRIPTOR,
            v1.ControllerInput.DESCRIPTOR,
            v1.HandState.DESCRIPTOR,
        )
        pf = PoseInFrame.DESCRIPTOR
        off = self._offsets

        def packed(desc, fields):
            out = []
            for field_name, packed_name in fields:
                a, b = off[packed_name]
                out.append((k(desc, field_name, "packed_double") + wire.varint(8 * (b - a)), a, b))
            return out

        self._ct_plan = self._tick_plan(ct)
        self._cm_packed = packed(cm, _COMMAND_PACKED)
        self._cm_raw = packed(cm, _COMMAND_RAW)
        self._k = {
            "cm_time": k(cm, "sim_time", "double"),
            "cm_tick": k(cm, "tick", "varint"),
            "cm_held": k(cm, "held", "packed_bool"),
            "wr_time": k(wr, "sim_time", "double"),
            "wr_tick": k(wr, "tick", "varint"),
            "wr_palms": k(wr, "palms", "repeated_message"),
            "pw_point": k(pw, "point", "message"),
            "pw_force": k(pw, "force", "message"),
            "pw_torque": k(pw, "torque", "message"),
            "pf_ts": k(pf, "timestamp", "message"),
            "pf_pose": k(pf, "pose", "message") + bytes([wire.PoseRecords.SIZE]),
            "ci_device_time": k(ci, "device_time", "double"),
            "ci_seq": k(ci, "seq", "varint"),
            "ci_receipt": k(ci, "receipt_time", "double"),
            "ci_hands": (k(ci, "left", "message"), k(ci, "right", "message")),
            "hs_grip": k(hs, "grip", "double"),
            "hs_trigger": k(hs, "trigger", "double"),
            "hs_buttons": k(hs, "buttons", "repeated_string"),
            "hs_tracked": k(hs, "tracked", "varint"),
            "hs_emulated": k(hs, "emulated_position", "varint"),
        }
        self._cm_controller = wire.delimited(
            k(cm, "controller", "string"), self.spec.controller.encode()
        )
        self._pw_names = [
            wire.delimited(k(pw, "name", "string"), n.encode()) for n in self.spec.palms
        ]
        frame_id = k(pf, "frame_id", "string")
        self._pf_torso = wire.delimited(frame_id, FRAME_TORSO.encode())
        self._pf_vr = wire.delimited(frame_id, FRAME_VR.encode())
        # teleop.v1.Pose, foxglove.Pose and HandState share their position and orientation
        # keys, so one record layout serves them all (checked here).
        pose = v1.Pose.DESCRIPTOR
        self._pose_keys = (k(pose, "position", "message"), k(pose, "orientation", "message"))
        for desc in (PoseInFrame.DESCRIPTOR.fields_by_name["pose"].message_type, hs):
            keys = (k(desc, "position", "message"), k(desc, "orientation", "message"))
            if keys != self._pose_keys:
                raise TypeError(f"{desc.full_name}: pose keys differ from teleop.v1.Pose's")
        self._poses = wire.PoseRecords(self._n_pose_records, *self._pose_keys)
        self._frame_poses: wire.PoseRecords | None = None  # sized to the frames of a tick
        self._buttons = {
            (mask, right): b"".join(
                wire.delimited(self._k["hs_buttons"], n.encode()) for n in button_names(mask, right)
            )
            for mask in range(8)
            for right in (False, True)
        }

    def _tick_plan(self, ct) -> list[tuple]:
        """How to write each ControlTick field of the tick table, in field order: an op code
        and what it needs (keys looked up by name in ``ct``, the message's descriptor, with
        their types checked; offsets into the packed tick's fixed block)."""
        k, off = wire.key, self._offsets
        plan: list[tuple] = []
        self._pose_start: dict[str, int] = {}
        n_poses = 0
        optional = [f.name for f in self.spec.schema.optional]
        for f in self.spec.schema.fields:
            if f.kind in _SCALAR_OPS:
                key = k(ct, f.name, "double" if f.kind == "double" else "varint")
                if f.source.startswith("spec."):
                    value = int(getattr(self.spec, f.source.removeprefix("spec.")))
                    plan.append((OP_CONST, key + wire.varint(value)))
                else:
                    plan.append((_SCALAR_OPS[f.kind], key, H[f.source]))
            elif f.kind == "doubles":
                a, b = off[f.name]
                prefix = k(ct, f.name, "packed_double") + wire.varint(8 * (b - a))
                if f.optional:
                    plan.append((OP_OPTIONAL, prefix, a, b, 1 << optional.index(f.name)))
                else:
                    plan.append((OP_DOUBLES, prefix, a, b))
            elif f.kind == "bools":
                plan.append((OP_BOOLS, k(ct, f.name, "packed_bool"), f.name))
            else:  # poses
                key = k(ct, f.name, "repeated_message") + bytes([wire.PoseRecords.SIZE])
                self._pose_start[f.name] = n_poses
                plan.append((OP_POSES, key, range(n_poses, n_poses + f.width)))
                n_poses += f.width
        self._n_pose_records = n_poses
        names = list(self._pose_start)
        if names:
            self._pose_block = (
                (off[f"{names[0]}_pos"][0], off[f"{names[-1]}_pos"][1]),
                (off[f"{names[0]}_quat"][0], off[f"{names[-1]}_quat"][1]),
            )
        return plan

    def _fill_poses(self, vec: np.ndarray) -> wire.PoseRecords:
        """The tick table's pose fields, in order, as pose records of this tick (their
        positions and quaternions are adjacent slots of the packed tick)."""
        (pa, pb), (qa, qb) = self._pose_block
        self._poses.fill(vec[pa:pb].reshape(-1, 3), vec[qa:qb].reshape(-1, 4))
        return self._poses

    def _control_tick(self, packed: UnpackedTick, poses: wire.PoseRecords) -> bytes:
        """The ControlTick's wire bytes, following the plan of :meth:`_tick_plan`."""
        head, fb = packed.head, packed.fixed_bytes
        parts: list = []
        for step in self._ct_plan:
            op = step[0]
            if op == OP_DOUBLES:
                parts += (step[1], fb[8 * step[2] : 8 * step[3]])
            elif op == OP_DOUBLE:
                parts += (step[1], wire.DOUBLE.pack(head[step[2]]))
            elif op == OP_VARINT:
                parts += (step[1], wire.varint(int(head[step[2]])))
            elif op == OP_BOOL:
                parts += (step[1], b"\x01" if head[step[2]] else b"\x00")
            elif op == OP_CONST:
                parts.append(step[1])
            elif op == OP_BOOLS:
                parts.append(wire.bools(step[1], packed.flags[step[2]]))
            elif op == OP_POSES:
                for i in step[2]:
                    parts += (step[1], poses.record(i))
            elif packed.present & step[4]:  # OP_OPTIONAL, present in this tick
                parts += (step[1], fb[8 * step[2] : 8 * step[3]])
        return b"".join(parts)

    def encode(self, packed: UnpackedTick) -> list[tuple[str, int, bytes]]:
        """Serialized messages of one tick as (topic, publish_time ns, bytes)."""
        K = self._k
        vec = packed.fixed
        fb = packed.fixed_bytes
        tick = packed.tick
        t = float(packed.t)
        t_ns = ns(t)
        t_b = wire.DOUBLE.pack(t)
        tick_b = wire.varint(tick)
        f = self._f
        hand_pos = f(vec, "hand_pos").reshape(2, 3)
        hand_quat = f(vec, "hand_quat").reshape(2, 4)
        poses = self._fill_poses(vec)
        target = self._pose_start["target"]
        out: list[tuple[str, int, bytes]] = [(TOPIC_TICK, t_ns, self._control_tick(packed, poses))]

        parts = [K["cm_time"], t_b, K["cm_tick"], tick_b, self._cm_controller]
        for prefix, a, b in self._cm_packed + (self._cm_raw if packed.has_raw else []):
            parts += (prefix, fb[8 * a : 8 * b])
        parts.append(wire.bools(K["cm_held"], packed.held))
        out.append((TOPIC_COMMAND, t_ns, b"".join(parts)))

        wrench = f(vec, "wrench").reshape(2, 6)
        tp, rt = self._torso_pose(vec)
        points = tp + hand_pos @ rt.T  # palm sites in the world frame
        parts = [K["wr_time"], t_b, K["wr_tick"], tick_b]
        for k in range(2):
            body = b"".join(
                (
                    self._pw_names[k],
                    wire.vec3_field(K["pw_point"], points[k]),
                    wire.vec3_field(K["pw_force"], wrench[k, :3]),
                    wire.vec3_field(K["pw_torque"], wrench[k, 3:]),
                )
            )
            parts.append(wire.delimited(K["wr_palms"], body))
        out.append((TOPIC_WRENCH, t_ns, b"".join(parts)))

        out.append((TOPIC_TF, t_ns, self._tf(vec, t_ns, hand_pos, hand_quat, rt)))

        ts = wire.timestamp(K["pf_ts"], t_ns)
        for k in range(2):
            out.append(
                (
                    TOPIC_IK_TARGET[k],
                    t_ns,
                    b"".join((ts, self._pf_torso, K["pf_pose"], poses.record(target + k))),
                )
            )
        if packed.reasons:
            msg = v1.SafetyEvent(sim_time=t, tick=tick, held=packed.held, reasons=packed.reasons)
            out.append((TOPIC_SAFETY, t_ns, msg.SerializeToString()))
        if len(packed.frame_poses):
            out += self._frames_wire(packed.frame_poses, packed.frame_scalars, t_b)
        return out

    def _frames_wire(
        self, poses: np.ndarray, scalars: np.ndarray, receipt_b: bytes
    ) -> list[tuple[str, int, bytes]]:
        K = self._k
        n = len(poses)
        if self._frame_poses is None or self._frame_poses.n < 4 * n:
            self._frame_poses = wire.PoseRecords(max(16, 4 * n), *self._pose_keys)
        # records 0..2n-1: the raw hand poses (HandState); 2n..4n-1: the z-up ones (PoseInFrame)
        raw_p = poses[:, [0, 1, 2, 7, 8, 9]].reshape(2 * n, 3)
        raw_q = poses[:, [3, 4, 5, 6, 10, 11, 12, 13]].reshape(2 * n, 4)
        zup_p, zup_q = raw_p.copy(), raw_q.copy()
        finite = np.isfinite(raw_p).all(axis=1) & np.isfinite(raw_q).all(axis=1)
        for i in np.flatnonzero(finite):
            zup_p[i] = yup_to_zup_position(raw_p[i])
            zup_q[i] = yup_to_zup_quat(raw_q[i])
        recs = self._frame_poses
        recs.fill(np.concatenate([raw_p, zup_p]), np.concatenate([raw_q, zup_q]))
        out = []
        for j in range(n):
            sc = scalars[j]
            device_t = float(sc[0])
            d_ns = ns(device_t)
            parts = [
                K["ci_device_time"],
                wire.DOUBLE.pack(device_t),
                K["ci_seq"],
                wire.varint(int(sc[1])),
                K["ci_receipt"],
                receipt_b,
            ]
            for k in range(2):
                s = 2 + 4 * k
                body = b"".join(
                    (
                        recs.record(2 * j + k),
                        K["hs_grip"],
                        wire.DOUBLE.pack(float(sc[s])),
                        K["hs_trigger"],
                        wire.DOUBLE.pack(float(sc[s + 1])),
                        self._buttons[int(sc[10 + k]) & 7, k == 1],
                        K["hs_tracked"],
                        b"\x01" if sc[s + 2] else b"\x00",
                        K["hs_emulated"],
                        b"\x01" if sc[s + 3] else b"\x00",
                    )
                )
                parts.append(wire.delimited(K["ci_hands"][k], body))
            out.append((TOPIC_CONTROLLER_INPUT, d_ns, b"".join(parts)))
            ts = wire.timestamp(K["pf_ts"], d_ns)
            for k in range(2):
                rec = recs.record(2 * n + 2 * j + k)
                out.append(
                    (TOPIC_VR_CONTROLLER[k], d_ns, b"".join((ts, self._pf_vr, K["pf_pose"], rec)))
                )
        return out

    # ------------------------------------------------------------------ the API reference
    def messages(self, packed: UnpackedTick) -> list[tuple[str, int, object]]:
        """The messages of one tick built through the protobuf API (what :meth:`encode` must
        serialize to)."""
        f = self._f
        vec = packed.fixed
        tick = packed.tick
        t = float(packed.t)
        t_ns = ns(t)
        spec = self.spec
        out: list[tuple[str, int, object]] = [(TOPIC_TICK, t_ns, self._tick_message(packed))]

        held = packed.held
        grippers = f(vec, "grippers").tolist()
        q_command = f(vec, "q_command").tolist()
        tau_ff = f(vec, "tau_ff").tolist()
        target_pos = f(vec, "target_pos").reshape(2, 3)
        target_quat = f(vec, "target_quat").reshape(2, 4)
        hand_pos = f(vec, "hand_pos").reshape(2, 3)
        hand_quat = f(vec, "hand_quat").reshape(2, 4)

        c = v1.Command(
            sim_time=t,
            tick=tick,
            controller=spec.controller,
            q_command=q_command,
            tau_ff_command=tau_ff,
            grippers=grippers,
            held=held,
        )
        if packed.has_raw:
            c.q_target.extend(f(vec, "q_raw").tolist())
            c.tau_ff.extend(f(vec, "tau_raw").tolist())
        out.append((TOPIC_COMMAND, t_ns, c))

        wrench = f(vec, "wrench").reshape(2, 6)
        tp, rt = self._torso_pose(vec)
        points = tp + hand_pos @ rt.T  # palm sites in the world frame
        w = v1.Wrench(sim_time=t, tick=tick)
        for k in range(2):
            pw = w.palms.add(name=spec.palms[k])
            _vec(pw.point, points[k])
            _vec(pw.force, wrench[k, :3])
            _vec(pw.torque, wrench[k, 3:])
        out.append((TOPIC_WRENCH, t_ns, w))

        out.append((TOPIC_TF, t_ns, self._tf(vec, t_ns, hand_pos, hand_quat, rt)))

        for k in range(2):
            pf = PoseInFrame(frame_id=FRAME_TORSO)
            _stamp(pf.timestamp, t_ns)
            _vec(pf.pose.position, target_pos[k])
            _quat(pf.pose.orientation, target_quat[k])
            out.append((TOPIC_IK_TARGET[k], t_ns, pf))

        if packed.reasons:
            out.append(
                (
                    TOPIC_SAFETY,
                    t_ns,
                    v1.SafetyEvent(sim_time=t, tick=tick, held=held, reasons=packed.reasons),
                )
            )
        for pose, sc in zip(packed.frame_poses, packed.frame_scalars, strict=True):
            out.extend(self._frame(pose, sc, t))
        return out

    def _tick_message(self, packed: UnpackedTick):
        """The ControlTick through the protobuf API, field by field from the tick table."""
        f, vec, head, schema = self._f, packed.fixed, packed.head, self.spec.schema
        m = self.tick_class()
        optional = [x.name for x in schema.optional]
        for fld in schema.fields:
            if fld.kind in _SCALAR_OPS:
                if fld.source.startswith("spec."):
                    value = getattr(self.spec, fld.source.removeprefix("spec."))
                else:
                    value = head[H[fld.source]]
                cast = {"double": float, "bool": bool}.get(fld.kind, int)
                setattr(m, fld.name, cast(value))
            elif fld.kind == "doubles":
                if fld.optional and not packed.present & (1 << optional.index(fld.name)):
                    continue
                getattr(m, fld.name).extend(f(vec, fld.name).tolist())
            elif fld.kind == "bools":
                getattr(m, fld.name).extend(packed.flags[fld.name])
            else:  # poses
                pos = f(vec, f"{fld.name}_pos").reshape(-1, 3)
                quat = f(vec, f"{fld.name}_quat").reshape(-1, 4)
                for k in range(fld.width):
                    p = getattr(m, fld.name).add()
                    _vec(p.position, pos[k])
                    _quat(p.orientation, quat[k])
        return m

    def _torso_pose(self, vec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World position (3,) and rotation matrix (3, 3) of the torso."""
        a = self._offsets["body_pos"][0] + 3 * self._torso
        b = self._offsets["body_quat"][0] + 4 * self._torso
        return vec[a : a + 3], quat_to_mat(vec[b : b + 4])

    def _tf(
        self,
        vec: np.ndarray,
        t_ns: int,
        hand_pos: np.ndarray,
        hand_quat: np.ndarray,
        rt: np.ndarray,
    ) -> bytes:
        pos = self._f(vec, "body_pos").reshape(-1, 3)
        quat = self._f(vec, "body_quat").reshape(-1, 4)
        tp, tq = pos[self._torso], quat[self._torso]
        n = len(pos)
        under = self._under_idx
        rel_pos, rel_quat = self._rel_pos, self._rel_quat
        rel_pos[:n] = pos
        rel_quat[:n] = quat
        rel_pos[under] = (pos[under] - tp) @ rt  # Rᵀ(p − p_torso), row-wise
        rel_quat[under] = quat[under] @ quat_left_matrix(tq, conj=True).T
        rel_pos[n:] = hand_pos
        rel_quat[n:] = hand_quat
        return self.tf.encode(t_ns, rel_pos, rel_quat)

    def _frame(
        self, pose: np.ndarray, scalars: np.ndarray, receipt_t: float
    ) -> list[tuple[str, int, object]]:
        device_t = float(scalars[0])
        d_ns = ns(device_t)
        msg = v1.ControllerInput(device_time=device_t, seq=int(scalars[1]), receipt_time=receipt_t)
        out: list[tuple[str, int, object]] = [(TOPIC_CONTROLLER_INPUT, d_ns, msg)]
        for k, hand in enumerate((msg.left, msg.right)):
            p, q, sc = frame_hand(pose, scalars, k)
            _vec(hand.position, p)
            _quat(hand.orientation, q)
            hand.grip = float(sc[0])
            hand.trigger = float(sc[1])
            mask = int(sc[2])
            if mask:
                hand.buttons.extend(button_names(mask, right=k == 1))
            hand.tracked = bool(sc[3])
            hand.emulated_position = bool(sc[4])
            pf = PoseInFrame(frame_id=FRAME_VR)
            _stamp(pf.timestamp, d_ns)
            if np.isfinite(p).all() and np.isfinite(q).all():
                _vec(pf.pose.position, yup_to_zup_position(p))
                _quat(pf.pose.orientation, yup_to_zup_quat(q))
            else:  # a bad packet: keep the stream regular, the NaNs say what happened
                _vec(pf.pose.position, p)
                _quat(pf.pose.orientation, q)
            out.append((TOPIC_VR_CONTROLLER[k], d_ns, pf))
        return out


def episode_event(
    kind: str, t: float, tick: int, episode: int, detail: str = "", source: str = "session"
) -> v1.EpisodeEvent:
    """An EpisodeEvent from a recorder event name (see :data:`EVENT_TYPES`)."""
    try:
        typ = EVENT_TYPES[kind]
    except KeyError:
        raise ValueError(
            f"unknown episode event {kind!r}; valid: {', '.join(EVENT_TYPES)}"
        ) from None
    return v1.EpisodeEvent(
        type=typ, sim_time=t, tick=tick, episode=episode, detail=detail, source=source
    )


def log_line(level: str, text: str, t: float, name: str = "record-session") -> Log:
    """A foxglove.Log line stamped with sim time ``t`` (s)."""
    msg = Log(level=LOG_LEVELS.get(level, Log.INFO), message=text, name=name)
    _stamp(msg.timestamp, ns(t))
    return msg


def mujoco_state(vec: np.ndarray) -> v1.MujocoState:
    """MujocoState from its packed form: tick, t, spec, mj_time, nq, nv, na, then the state."""
    return v1.MujocoState(
        tick=int(vec[0]),
        sim_time=float(vec[1]),
        spec=int(vec[2]),
        mj_time=float(vec[3]),
        nq=int(vec[4]),
        nv=int(vec[5]),
        na=int(vec[6]),
        state=vec[7:].tolist(),
    )


def scene_update(geoms: Sequence[dict], t: float = 0.0) -> SceneUpdate:
    """Foxglove SceneUpdate with one frame-locked entity per frame holding its geoms' primitives.

    Each geom dict has ``frame`` (body name or FRAME_WORLD), ``name``, ``type`` (mjtGeom),
    ``size`` (3, MuJoCo sizes), ``pos`` (3) and ``quat`` (4, wxyz) in that frame, ``rgba`` (4).
    Capsules become a cylinder and two spheres; planes a thin box (an infinite plane a 4 m one);
    meshes and height fields are skipped.
    """
    by_frame: dict[str, list[dict]] = {}
    for g in geoms:
        by_frame.setdefault(g["frame"], []).append(g)
    upd = SceneUpdate()
    t_ns = ns(t)
    for frame, items in by_frame.items():
        ent = upd.entities.add(frame_id=frame, id=f"geoms/{frame}", frame_locked=True)
        _stamp(ent.timestamp, t_ns)
        for g in items:
            _add_primitive(ent, g)
        if not (ent.cubes or ent.spheres or ent.cylinders):
            del upd.entities[-1]
    return upd


def _add_primitive(ent: SceneEntity, g: dict) -> None:
    typ = int(g["type"])
    size = np.asarray(g["size"], dtype=float)
    pos = np.asarray(g["pos"], dtype=float)
    quat = np.asarray(g["quat"], dtype=float)
    r, gg, b, a = (float(x) for x in g["rgba"])

    def pose(p, target) -> None:
        _vec(target.position, p)
        _quat(target.orientation, quat)

    def color(target) -> None:
        target.r, target.g, target.b, target.a = r, gg, b, a

    if typ == GEOM_BOX:
        prim = CubePrimitive()
        pose(pos, prim.pose)
        _vec(prim.size, 2 * size)
        color(prim.color)
        ent.cubes.append(prim)
    elif typ == GEOM_PLANE:
        half = [s if s > 0 else 2.0 for s in size[:2]]
        prim = CubePrimitive()
        pose(pos, prim.pose)
        _vec(prim.size, [2 * half[0], 2 * half[1], 0.001])
        color(prim.color)
        ent.cubes.append(prim)
    elif typ in (GEOM_SPHERE, GEOM_ELLIPSOID):
        prim = SpherePrimitive()
        pose(pos, prim.pose)
        d = 2 * size if typ == GEOM_ELLIPSOID else np.full(3, 2 * size[0])
        _vec(prim.size, d)
        color(prim.color)
        ent.spheres.append(prim)
    elif typ in (GEOM_CYLINDER, GEOM_CAPSULE):
        prim = CylinderPrimitive()
        pose(pos, prim.pose)
        _vec(prim.size, [2 * size[0], 2 * size[0], 2 * size[1]])
        prim.bottom_scale = prim.top_scale = 1.0
        color(prim.color)
        ent.cylinders.append(prim)
        if typ == GEOM_CAPSULE:
            axis = quat_to_mat(quat)[:, 2] * size[1]
            for end in (pos + axis, pos - axis):
                s = SpherePrimitive()
                pose(end, s.pose)
                _vec(s.size, np.full(3, 2 * size[0]))
                color(s.color)
                ent.spheres.append(s)
