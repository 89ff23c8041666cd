"""The control tick is defined once (teleop_data/schemas/tick.py): the .proto, the packer, the
wire encoder, its protobuf-API reference and the converter's reader all follow the table, and a
field added to the table reaches each of them."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from google.protobuf.descriptor import FieldDescriptor

from conversions.errors import RecordingError
from conversions.recording import TickArrays, tick_columns
from recorders.encode import EpisodeSpec, TickEncoder
from recorders.packing import TickPacker, unpack
from recorders.recorder import tf_bodies
from teleop_data.loop import TickRecord
from teleop_data.schemas import TOPIC_TICK, v1
from teleop_data.schemas.generate import TELEOP_PROTO, proto_text
from teleop_data.schemas.tick import CONTROL_TICK, TickField, message_class

_TYPES = {
    "double": FieldDescriptor.TYPE_DOUBLE,
    "doubles": FieldDescriptor.TYPE_DOUBLE,
    "uint64": FieldDescriptor.TYPE_UINT64,
    "uint32": FieldDescriptor.TYPE_UINT32,
    "bool": FieldDescriptor.TYPE_BOOL,
    "bools": FieldDescriptor.TYPE_BOOL,
    "poses": FieldDescriptor.TYPE_MESSAGE,
}


def _described(desc) -> list[tuple[int, str, int, bool]]:
    return sorted((f.number, f.name, f.type, f.is_repeated) for f in desc.fields)


def _table(schema) -> list[tuple[int, str, int, bool]]:
    return [
        (f.number, f.name, _TYPES[f.kind], f.kind in ("doubles", "bools", "poses"))
        for f in schema.fields
    ]


def test_the_proto_and_its_generated_class_follow_the_table() -> None:
    text = TELEOP_PROTO.read_text(encoding="utf-8")
    assert proto_text(text) == text, "run `python -m teleop_data.schemas.generate`"
    assert _described(v1.ControlTick.DESCRIPTOR) == _table(CONTROL_TICK)
    assert message_class() is v1.ControlTick


def test_every_consumer_has_a_place_for_every_field(scene) -> None:
    from operator import attrgetter

    from recorders.packing import TickLayout

    layout = TickLayout(3)
    for f in CONTROL_TICK.doubles:
        a, b = layout.offsets[f.name]
        assert b - a == f.width, f.name
    for f in CONTROL_TICK.poses:
        assert np.diff(layout.offsets[f"{f.name}_pos"])[0] == 3 * f.width
        assert np.diff(layout.offsets[f"{f.name}_quat"])[0] == 4 * f.width
    columns = {f.name for f in dataclasses.fields(TickArrays)}
    assert {f.column for f in CONTROL_TICK.fields if f.column} <= columns
    scene.loop.reset(1)
    rec = scene.loop.tick()
    for f in CONTROL_TICK.vectors:  # every vector's source is a TickRecord attribute
        value = attrgetter(f.source)(rec)
        assert (value is None and f.optional) or np.shape(value) == (f.width,), f.name
    for f in CONTROL_TICK.poses:
        assert np.shape(getattr(rec, f"{f.source}_pos")) == (f.width, 3), f.name
        assert np.shape(getattr(rec, f"{f.source}_quat")) == (f.width, 4), f.name


@dataclasses.dataclass
class _ExtendedRecord(TickRecord):
    extra_values: np.ndarray | None = None
    extra_flags: np.ndarray | None = None


EXTRA = TickField(40, "extra", "doubles", "a test vector, m", 3, source="extra_values")
EXTRA_FLAGS = TickField(41, "extra_flags", "bools", "test flags", 3)


def _encoded(scene, schema, records, spec_episode: int = 5) -> list[tuple[object, bytes]]:
    names, parents, _ = tf_bodies(scene.sim.model)
    spec = EpisodeSpec(spec_episode, "ik", names, parents, ("left_palm", "right_palm"), schema)
    encoder, packer = TickEncoder(spec), TickPacker(len(names), schema)
    d = scene.sim.data
    cls = message_class(schema)
    out = []
    for i, rec in enumerate(records):
        packed = unpack(packer.layout, packer.pack(rec, None, i, 0, d.xpos[1:], d.xquat[1:]))
        topic, _, data = encoder.encode(packed)[0]
        assert topic == TOPIC_TICK
        ref = encoder.messages(packed)[0][2]
        parsed = cls.FromString(data)
        assert parsed == ref  # the wire bytes parse back equal to the protobuf API's message
        out.append((parsed, data))
    return out


def test_a_field_added_to_the_table_reaches_every_consumer(scene) -> None:
    schema = CONTROL_TICK.with_field(EXTRA).with_field(EXTRA_FLAGS)
    assert "repeated double extra = 40;" in schema.proto_message()
    assert "repeated bool extra_flags = 41;" in schema.proto_message()
    scene.loop.reset(2)
    records = []
    for i in range(4):
        base = scene.loop.tick()
        fields = {f.name: getattr(base, f.name) for f in dataclasses.fields(TickRecord)}
        records.append(
            _ExtendedRecord(
                **fields,
                extra_values=np.array([i, -0.5 * i, 1e-3]),
                extra_flags=np.array([i % 2 == 0, True, False]),
            )
        )
    items = _encoded(scene, schema, records)
    assert [list(m.extra) for m, _ in items] == [r.extra_values.tolist() for r in records]
    cols = tick_columns(items, Path("x.mcap"), schema=schema)
    np.testing.assert_array_equal(cols["extra"], np.stack([r.extra_values for r in records]))
    np.testing.assert_array_equal(cols["extra_flags"], np.stack([r.extra_flags for r in records]))
    np.testing.assert_array_equal(cols["q"], np.stack([r.q for r in records]))
    assert "episode" not in cols  # no column: not read


def test_optional_fields_are_absent_without_values_and_exact_with(scene) -> None:
    scene.loop.reset(4)
    plain = [scene.loop.tick() for _ in range(3)]
    rng = np.random.default_rng(0)
    labelled = [
        dataclasses.replace(
            r, expert_q_command=rng.normal(size=14), expert_tau_ff=rng.normal(size=14)
        )
        for r in plain
    ]
    without = _encoded(scene, CONTROL_TICK, plain)
    assert all(len(m.expert_q_command) == 0 and len(m.expert_tau_ff) == 0 for m, _ in without)
    cols = tick_columns(list(without), Path("x.mcap"))
    assert cols["expert_q_command"] is None and cols["expert_tau_ff"] is None
    with_ = _encoded(scene, CONTROL_TICK, labelled)
    cols = tick_columns(list(with_), Path("x.mcap"))
    np.testing.assert_array_equal(cols["expert_q_command"], [r.expert_q_command for r in labelled])
    np.testing.assert_array_equal(cols["expert_tau_ff"], [r.expert_tau_ff for r in labelled])
    # A file where some ticks carry labels and others do not is refused, naming the tick.
    mixed = [without[0], with_[1], with_[2]]
    with pytest.raises(RecordingError, match="expert_q_command has 0 values in tick 0"):
        tick_columns(mixed, Path("x.mcap"))


def test_the_old_tick_bytes_are_unchanged_without_labels(scene) -> None:
    """Without labels a tick's wire bytes are those of the schema before fields 20/21: the
    same message built through the protobuf API with the old fields only serializes equal."""
    scene.loop.reset(6)
    records = [scene.loop.tick() for _ in range(3)]
    old_fields = tuple(f for f in CONTROL_TICK.fields if f.number <= 19)
    for parsed, data in _encoded(scene, CONTROL_TICK, records):
        assert not any(f.number > 19 for f, _ in parsed.ListFields())
        assert {f.name for f, _ in parsed.ListFields()} <= {f.name for f in old_fields}
        assert v1.ControlTick.FromString(data) == parsed


def test_control_tick_bytes_equal_the_protobuf_librarys(scene) -> None:
    """Byte for byte: where no scalar is at its default (which the library leaves out and the
    wire encoder writes), the encoder's ControlTick is the library's serialization."""
    names, parents, _ = tf_bodies(scene.sim.model)
    spec = EpisodeSpec(5, "ik", names, parents, ("left_palm", "right_palm"))
    encoder, packer = TickEncoder(spec), TickPacker(len(names))
    d = scene.sim.data
    scene.loop.reset(7)
    recs = [r for r in (scene.loop.tick() for _ in range(40)) if r.frames][:4]
    rng = np.random.default_rng(1)
    checked = 0
    for i, r in enumerate(recs):
        labels = {"expert_q_command": rng.normal(size=14), "expert_tau_ff": rng.normal(size=14)}
        for rec in (
            dataclasses.replace(r, success=True),
            dataclasses.replace(r, success=True, **labels),
        ):
            packed = unpack(
                packer.layout, packer.pack(rec, None, 3 + i, 0, d.xpos[1:], d.xquat[1:])
            )
            data = encoder.encode(packed)[0][2]
            ref = encoder.messages(packed)[0][2]
            assert data == ref.SerializeToString(deterministic=True)
            checked += 1
    assert checked == 8


def test_a_recording_without_labels_packs_no_optional_slots() -> None:
    from recorders.packing import TickLayout

    base = CONTROL_TICK.without_optional()
    assert [f.number for f in base.fields] == list(range(1, 20))  # the /1 tick
    widths = sum(f.width for f in CONTROL_TICK.optional)
    # the DAgger labels (2 × 14) and the DDS link (5)
    assert widths == 28 + 5 and TickLayout(3, base).fixed == TickLayout(3).fixed - widths
    assert message_class(base) is v1.ControlTick  # a subset of the generated class's fields


def test_a_robot_session_packs_the_link_and_no_labels() -> None:
    from recorders.packing import TickLayout
    from teleop_data.schemas.tick import LINK_FIELDS

    link = CONTROL_TICK.with_optional(LINK_FIELDS)
    assert [f.name for f in link.optional] == ["link"]
    base = CONTROL_TICK.without_optional()
    assert TickLayout(3, link).fixed == TickLayout(3, base).fixed + 5
    with pytest.raises(KeyError, match="not optional tick fields"):
        CONTROL_TICK.with_optional(("q",))
