"""The wire encoder of the writer's per-tick messages parses back equal to the same messages
built through the protobuf API, for real ticks and for edge cases."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from recorders.encode import EpisodeSpec, TickEncoder
from recorders.packing import TickPacker, unpack
from recorders.recorder import tf_bodies
from recorders.wire import delimited, key, varint
from teleop_data import schemas
from teleop_data.schemas import v1
from teleop_data.vr_input import ControllerFrame, HandInput


def _check(encoder: TickEncoder, packed) -> int:
    fast = encoder.encode(packed)
    ref = encoder.messages(packed)
    assert [(t, p) for t, p, _ in fast] == [(t, p) for t, p, _ in ref]
    for (topic, _, data), (_, _, msg) in zip(fast, ref, strict=True):
        if isinstance(msg, bytes):
            assert data == msg, topic
            continue
        parsed = schemas.decode(schemas.TOPIC_SCHEMAS[topic], data)
        assert parsed == msg, topic
    return len(fast)


@pytest.fixture(scope="module")
def parts(scene):
    names, parents, _ = tf_bodies(scene.sim.model)
    spec = EpisodeSpec(3, "ik_gravity", names, parents, ("left_palm", "right_palm"))
    return TickEncoder(spec), TickPacker(len(names))


def test_real_ticks_encode_like_the_api(scene, parts) -> None:
    encoder, packer = parts
    scene.loop.reset(11)
    d = scene.sim.data
    n = 0
    for i in range(120):
        r = scene.loop.tick()
        raw = scene.ctrl.last if i % 2 else None
        n += _check(
            encoder, unpack(packer.layout, packer.pack(r, raw, i, 7, d.xpos[1:], d.xquat[1:]))
        )
    assert n > 120 * 7


def test_edge_cases_encode_like_the_api(scene, parts) -> None:
    encoder, packer = parts
    scene.loop.reset(12)
    r = scene.loop.tick()
    d = scene.sim.data
    left = HandInput(
        position=[np.nan, 1, 2],
        orientation=[1, 0, 0, 0],
        buttons={"X", "Y"},
        tracked=False,
        emulated_position=True,
        grip=1.0,
        trigger=0.25,
    )
    right = HandInput(
        position=[0.1, 1.2, -0.3],
        orientation=[0.5, 0.5, -0.5, 0.5],
        buttons={"A", "B", "thumbstick"},
    )
    frames = [ControllerFrame(left, right, device_time=12345.678, seq=2**40)] * 3
    for changes in (
        {"frames": frames, "reasons": ("both: stale input",), "success": True},
        {"frames": [], "t": 0.0},
        {"t": 1e6, "held": np.array([True, False])},
    ):
        rec = dataclasses.replace(r, **changes)
        packed = unpack(packer.layout, packer.pack(rec, None, 2**33, 0, d.xpos[1:], d.xquat[1:]))
        _check(encoder, packed)


def test_wire_keys_follow_the_schema() -> None:
    assert key(v1.ControlTick.DESCRIPTOR, "q", "packed_double") == bytes([4 << 3 | 2])
    assert key(v1.ControlTick.DESCRIPTOR, "sim_time", "double") == bytes([1 << 3 | 1])
    with pytest.raises(TypeError, match="not a packed_double"):
        key(v1.ControlTick.DESCRIPTOR, "tick", "packed_double")
    assert varint(300) == b"\xac\x02" and varint(0) == b"\x00"
    msg = v1.EpisodeEvent.FromString(
        delimited(key(v1.EpisodeEvent.DESCRIPTOR, "detail", "string"), "é".encode())
    )
    assert msg.detail == "é"
