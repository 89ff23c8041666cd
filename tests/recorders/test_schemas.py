"""The message schemas: generated code up to date, every message type round-trips, exact
Foxglove names, self-contained schema data."""

from __future__ import annotations

import numpy as np
import pytest
from google.protobuf import descriptor_pool
from google.protobuf.descriptor import FieldDescriptor
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from google.protobuf.message_factory import GetMessageClass

from teleop_data import schemas
from teleop_data.schemas import v1


def _fill(msg, depth: int = 0) -> None:
    """Set every field of ``msg`` to a non-default value (recursively, repeated fields twice)."""
    for f in msg.DESCRIPTOR.fields:
        repeated = f.is_repeated
        if f.type == FieldDescriptor.TYPE_MESSAGE:
            if f.message_type.full_name == "google.protobuf.Timestamp":
                items = [getattr(msg, f.name).add() if repeated else getattr(msg, f.name)]
                for ts in items:
                    ts.seconds, ts.nanos = 12, 345
                continue
            targets = (
                [getattr(msg, f.name).add(), getattr(msg, f.name).add()]
                if repeated
                else [getattr(msg, f.name)]
            )
            for t in targets:
                _fill(t, depth + 1)
            continue
        values = _values(f)
        if repeated:
            getattr(msg, f.name).extend(values)
        else:
            setattr(msg, f.name, values[0])


def _values(f: FieldDescriptor) -> list:
    t = f.type
    if t in (FieldDescriptor.TYPE_DOUBLE, FieldDescriptor.TYPE_FLOAT):
        return [1.25, -2.5e-7]
    if t == FieldDescriptor.TYPE_BOOL:
        return [True, True]
    if t == FieldDescriptor.TYPE_STRING:
        return ["left: pose jump 0.120 m > 0.060 m", "ü"]
    if t == FieldDescriptor.TYPE_BYTES:
        return [b"\x00\x01", b"\xff"]
    if t == FieldDescriptor.TYPE_ENUM:
        return [f.enum_type.values[-1].number, f.enum_type.values[1].number]
    return [7, 2**40 if t in (FieldDescriptor.TYPE_UINT64, FieldDescriptor.TYPE_INT64) else 3]


def _all_set(msg) -> bool:
    for f in msg.DESCRIPTOR.fields:
        v = getattr(msg, f.name)
        if f.is_repeated:
            if len(v) == 0:
                return False
            if f.type == FieldDescriptor.TYPE_MESSAGE and not all(_all_set(x) for x in v):
                return False
        elif f.type == FieldDescriptor.TYPE_MESSAGE:
            if not msg.HasField(f.name) or not _all_set(v):
                return False
        elif v == f.default_value:
            return False
    return True


V1_TYPES = sorted(v1.DESCRIPTOR.message_types_by_name)


def test_generated_modules_are_up_to_date() -> None:
    pytest.importorskip("grpc_tools")
    from teleop_data.schemas.generate import stale_files

    assert stale_files() == [], "run `python teleop_data/schemas/generate.py`"


@pytest.mark.parametrize("name", V1_TYPES)
def test_every_teleop_message_round_trips(name: str) -> None:
    cls = getattr(v1, name)
    msg = cls()
    _fill(msg)
    assert _all_set(msg), f"the filler missed a field of {name}"
    back = cls.FromString(msg.SerializeToString())
    assert back == msg
    assert _all_set(back)


@pytest.mark.parametrize("schema", sorted(schemas.MESSAGE_CLASSES))
def test_every_recorded_schema_round_trips_through_its_own_schema_data(schema: str) -> None:
    """What a reader without our code does: build the class from the MCAP schema data."""
    cls = schemas.message_class(schema)
    msg = cls()
    _fill(msg)
    fds = FileDescriptorSet.FromString(schemas.file_descriptor_set(cls))
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    dyn = GetMessageClass(pool.FindMessageTypeByName(schema))
    back = dyn.FromString(msg.SerializeToString())
    assert back.SerializeToString(deterministic=True) == msg.SerializeToString(deterministic=True)
    assert schemas.decode(schema, msg.SerializeToString()) == msg


def test_foxglove_schema_names_are_exact() -> None:
    ts = schemas.TOPIC_SCHEMAS
    assert ts["/tf"] == "foxglove.FrameTransforms"
    assert ts["/scene"] == "foxglove.SceneUpdate"
    assert ts["/log"] == "foxglove.Log"
    for topic in (*schemas.TOPIC_IK_TARGET, *schemas.TOPIC_VR_CONTROLLER):
        assert ts[topic] == "foxglove.PoseInFrame"
    for name in (
        "foxglove.FrameTransforms",
        "foxglove.PoseInFrame",
        "foxglove.SceneUpdate",
        "foxglove.Log",
    ):
        assert schemas.MESSAGE_CLASSES[name].DESCRIPTOR.full_name == name
    assert {s for s in ts.values() if not s.startswith("foxglove.")} == {
        f"teleop.v1.{n}"
        for n in (
            "ControlTick",
            "Command",
            "MujocoState",
            "Wrench",
            "ControllerInput",
            "EpisodeEvent",
            "SafetyEvent",
            "RecorderHealth",
        )
    }


def test_unknown_schema_names_the_known_ones() -> None:
    with pytest.raises(KeyError, match="teleop.v1.ControlTick"):
        schemas.message_class("teleop.v1.Nope")


def test_quaternion_boundary_round_trip() -> None:
    wxyz = (0.5, -0.5, 0.5, -0.5)
    q = v1.Quat(**schemas.quat_fields(wxyz))
    assert (q.x, q.y, q.z, q.w) == (-0.5, 0.5, -0.5, 0.5)
    assert schemas.quat_wxyz(q) == wxyz
    assert np.allclose(
        schemas.quat_wxyz(v1.Quat(**schemas.quat_fields([1, 0, 0, 0]))), [1, 0, 0, 0]
    )
