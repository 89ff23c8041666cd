"""Message schemas and the MCAP layout shared by the recorder and the converter
(docs/design.md § Recording).

Everything a reader of a recording needs without importing ``recorders``: topic names, which
schema each topic carries, the names of the metadata records and the model attachment, and the
protobuf classes (Foxglove's for what viewers draw, our own ``teleop.v1`` for the rest).

Quaternions: MuJoCo order (w, x, y, z) inside the flat contract vectors; named fields (x, y, z, w
as Foxglove spells them) in every message pose. :func:`quat_fields` and :func:`quat_wxyz` are the
boundary. See ``docs/recording.md`` for the full layout and the versioning rules.
"""

from __future__ import annotations

from collections.abc import Sequence

from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf.descriptor import FileDescriptor
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from google.protobuf.message import Message

from teleop_data.schemas.teleop.v1 import teleop_pb2 as v1

SCHEMA_PACKAGE = "teleop.v1"
"""The protobuf package of our own messages (see ``teleop/v1/teleop.proto``)."""
RECORDING_FORMAT = "g1-teleop-mcap/3"
"""Version of the file layout (topics, metadata records, attachment) and of the tick table
(:mod:`teleop_data.schemas.tick`). Bumped when a reader of the previous version would misread
a file, and when the tick table changes. Readers read every version in
:data:`READABLE_FORMATS`. /2: ControlTick may carry the expert's command (DAgger labels,
fields 20–21; the ``episode`` record then names the ``expert``, ``beta`` and the ``driver``).
/3: ControlTick may carry a robot's DDS link (field 22, ``link``; the ``episode`` record then
names the ``robot``, its ``robot_config`` and ``link_safety``)."""
READABLE_FORMATS = ("g1-teleop-mcap/1", "g1-teleop-mcap/2", "g1-teleop-mcap/3")
"""Every format this code reads: /1 files are /2 files without labels, /2 files are /3 files
without a link."""
MESSAGE_ENCODING = "protobuf"

# ----------------------------------------------------------------------------- topics
TOPIC_TICK = "/teleop/tick"
TOPIC_COMMAND = "/teleop/command"
TOPIC_MUJOCO_STATE = "/teleop/mujoco_state"
TOPIC_WRENCH = "/teleop/wrench"
TOPIC_CONTROLLER_INPUT = "/teleop/controller_input"
TOPIC_EPISODE = "/teleop/episode"
TOPIC_SAFETY = "/teleop/safety"
TOPIC_HEALTH = "/teleop/recorder_health"
TOPIC_TF = "/tf"
TOPIC_SCENE = "/scene"
TOPIC_LOG = "/log"
TOPIC_IK_TARGET = ("/ik/left/target", "/ik/right/target")
TOPIC_VR_CONTROLLER = ("/vr/left/controller", "/vr/right/controller")

FOXGLOVE_FRAME_TRANSFORMS = "foxglove.FrameTransforms"
FOXGLOVE_POSE_IN_FRAME = "foxglove.PoseInFrame"
FOXGLOVE_SCENE_UPDATE = "foxglove.SceneUpdate"
FOXGLOVE_LOG = "foxglove.Log"

MESSAGE_CLASSES: dict[str, type[Message]] = {
    cls.DESCRIPTOR.full_name: cls
    for cls in (
        FrameTransforms,
        PoseInFrame,
        SceneUpdate,
        Log,
        v1.ControlTick,
        v1.Command,
        v1.MujocoState,
        v1.Wrench,
        v1.ControllerInput,
        v1.EpisodeEvent,
        v1.SafetyEvent,
        v1.RecorderHealth,
    )
}
"""Schema name (protobuf full name) → message class, for every schema a recording uses."""

TOPIC_SCHEMAS: dict[str, str] = {
    TOPIC_TICK: "teleop.v1.ControlTick",
    TOPIC_COMMAND: "teleop.v1.Command",
    TOPIC_MUJOCO_STATE: "teleop.v1.MujocoState",
    TOPIC_WRENCH: "teleop.v1.Wrench",
    TOPIC_CONTROLLER_INPUT: "teleop.v1.ControllerInput",
    TOPIC_EPISODE: "teleop.v1.EpisodeEvent",
    TOPIC_SAFETY: "teleop.v1.SafetyEvent",
    TOPIC_HEALTH: "teleop.v1.RecorderHealth",
    TOPIC_TF: FOXGLOVE_FRAME_TRANSFORMS,
    TOPIC_SCENE: FOXGLOVE_SCENE_UPDATE,
    TOPIC_LOG: FOXGLOVE_LOG,
    **{t: FOXGLOVE_POSE_IN_FRAME for t in TOPIC_IK_TARGET + TOPIC_VR_CONTROLLER},
}
"""Every topic of a recording and the schema (protobuf full name) of its messages."""

# ----------------------------------------------------------------------------- records
METADATA_SESSION = "session"
"""Metadata record: recording format, versions, rates, joint names, conventions."""
METADATA_EPISODE = "episode"
"""Metadata record: task, seed, controller, input, force, gains, model hash, layout."""
METADATA_SUMMARY = "episode_summary"
"""Metadata record at the end: outcome, marks, success, ticks, drops, events (JSON)."""
METADATA_RECOVERY = "recovery"
"""Metadata record that recovery adds to a file rebuilt from a ``.part``."""
ATTACHMENT_MODEL = "model.mjb"
"""Attachment: the compiled MuJoCo model (MJB) after the task's reset of this episode."""
MEDIA_TYPE_MJB = "application/x-mujoco-mjb"

FRAME_WORLD = "world"
FRAME_TORSO = "torso_link"
FRAME_VR = "vr_origin"
"""Frame of ``/vr/*/controller``: the device's reference space with axes turned z-up (x forward,
y left). It has no transform to the robot: the clutch maps controller motion relatively."""


def message_class(schema_name: str) -> type[Message]:
    """The protobuf class of ``schema_name``; raises KeyError naming the known schemas."""
    try:
        return MESSAGE_CLASSES[schema_name]
    except KeyError:
        raise KeyError(
            f"unknown schema {schema_name!r}; known: {', '.join(sorted(MESSAGE_CLASSES))}"
        ) from None


def decode(schema_name: str, data: bytes) -> Message:
    """Parse one message of ``schema_name`` from its serialized bytes."""
    msg = message_class(schema_name)()
    msg.ParseFromString(data)
    return msg


def file_descriptor_set(cls: type[Message]) -> bytes:
    """Serialized ``FileDescriptorSet`` of ``cls``'s file and its dependencies (dependencies
    first): the schema data MCAP's protobuf profile asks for."""
    fds = FileDescriptorSet()
    seen: set[str] = set()

    def add(fd: FileDescriptor) -> None:
        for dep in fd.dependencies:
            if dep.name not in seen:
                seen.add(dep.name)
                add(dep)
        fd.CopyToProto(fds.file.add())

    seen.add(cls.DESCRIPTOR.file.name)
    add(cls.DESCRIPTOR.file)
    return fds.SerializeToString()


def quat_fields(wxyz: Sequence[float]) -> dict[str, float]:
    """MuJoCo (w, x, y, z) → the named fields of a Foxglove/teleop.v1 quaternion."""
    w, x, y, z = (float(v) for v in wxyz)
    return {"x": x, "y": y, "z": z, "w": w}


def quat_wxyz(q: Message) -> tuple[float, float, float, float]:
    """A message quaternion (named fields) → MuJoCo (w, x, y, z)."""
    return (q.w, q.x, q.y, q.z)


__all__ = [
    "ATTACHMENT_MODEL",
    "FOXGLOVE_FRAME_TRANSFORMS",
    "FOXGLOVE_LOG",
    "FOXGLOVE_POSE_IN_FRAME",
    "FOXGLOVE_SCENE_UPDATE",
    "FRAME_TORSO",
    "FRAME_VR",
    "FRAME_WORLD",
    "MEDIA_TYPE_MJB",
    "MESSAGE_CLASSES",
    "MESSAGE_ENCODING",
    "METADATA_EPISODE",
    "METADATA_RECOVERY",
    "METADATA_SESSION",
    "METADATA_SUMMARY",
    "READABLE_FORMATS",
    "RECORDING_FORMAT",
    "SCHEMA_PACKAGE",
    "TOPIC_COMMAND",
    "TOPIC_CONTROLLER_INPUT",
    "TOPIC_EPISODE",
    "TOPIC_HEALTH",
    "TOPIC_IK_TARGET",
    "TOPIC_LOG",
    "TOPIC_MUJOCO_STATE",
    "TOPIC_SAFETY",
    "TOPIC_SCENE",
    "TOPIC_SCHEMAS",
    "TOPIC_TF",
    "TOPIC_TICK",
    "TOPIC_VR_CONTROLLER",
    "TOPIC_WRENCH",
    "decode",
    "file_descriptor_set",
    "message_class",
    "quat_fields",
    "quat_wxyz",
    "v1",
]
