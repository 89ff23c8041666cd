"""The control tick, defined once: every field of ``teleop.v1.ControlTick`` in one table.

:data:`TICK_FIELDS` is the source. From it come

- the ``ControlTick`` message of ``teleop/v1/teleop.proto`` (written between its ``BEGIN/END
  GENERATED`` lines by ``python -m teleop_data.schemas.generate``, checked by ``--check`` and a
  test), and so the generated ``teleop_pb2`` class;
- the recorder's packed tick (``recorders/packing.py``: which ``TickRecord`` attributes travel
  through the queue, in which slots);
- the writer's wire encoder and its protobuf-API reference (``recorders/encode.py``);
- the converter's reader (``conversions/recording.py``: one array per field).

Adding a field is one row here (a new number, never a reused one; see the versioning rules in
``docs/recording.md``), ``python -m teleop_data.schemas.generate``, and, where the converter
should keep it, the matching attribute of ``conversions.recording.TickArrays``.

Kinds: ``double``/``uint64``/``uint32``/``bool`` are scalars from the packed tick's head
(``source`` names the :data:`recorders.packing.HEAD` entry, or ``spec.episode`` for the
episode's index); ``doubles``/``bools`` are flat vectors of ``width`` values per tick taken from
the ``TickRecord`` attribute ``source`` (dotted for nested ones, e.g. ``obs.vr``); ``poses`` are
``width`` ``Pose`` messages from the attributes ``<source>_pos`` ((width, 3) m) and
``<source>_quat`` ((width, 4) wxyz). An ``optional`` vector may be absent from a tick (its
``TickRecord`` attribute is None): the message then carries no values for it, and a reader
finds 0 values in every tick of a file written without it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property, lru_cache

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from teleop_data.contract import ENV_STATE_DIM, STATE_DIM, TASK_DIM, VR_DIM

SCALAR_KINDS = ("double", "uint64", "uint32", "bool")
VECTOR_KINDS = ("doubles", "bools")
KINDS = (*SCALAR_KINDS, *VECTOR_KINDS, "poses")
PROTO_TYPES = {
    "double": "double",
    "uint64": "uint64",
    "uint32": "uint32",
    "bool": "bool",
    "doubles": "repeated double",
    "bools": "repeated bool",
    "poses": "repeated Pose",
}


@dataclass(frozen=True)
class TickField:
    """One field of ``ControlTick``: its protobuf ``number`` and ``name``, ``kind`` (see the
    module doc), ``width`` (values or poses per tick), where the recorder takes it from
    (``source``), the :class:`conversions.recording.TickArrays` attribute the reader fills
    (``column``; "" for none), ``optional`` (vectors only), and the ``.proto`` comment."""

    number: int
    name: str
    kind: str
    doc: str
    width: int = 1
    source: str = ""
    column: str | None = None
    optional: bool = False

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(
                f"TickField {self.name!r}: unknown kind {self.kind!r}; valid: {', '.join(KINDS)}"
            )
        if not (isinstance(self.number, int) and 1 <= self.number < 2**29):
            raise ValueError(f"TickField {self.name!r}: bad field number {self.number!r}")
        if self.kind in SCALAR_KINDS and self.width != 1:
            raise ValueError(f"TickField {self.name!r}: a scalar has width 1, got {self.width}")
        if self.width < 1:
            raise ValueError(f"TickField {self.name!r}: width must be ≥ 1, got {self.width}")
        if self.optional and self.kind != "doubles":
            raise ValueError(f"TickField {self.name!r}: only `doubles` fields can be optional")
        if not self.source:
            object.__setattr__(self, "source", self.name)
        if self.column is None:
            object.__setattr__(self, "column", self.name)

    @property
    def dtype(self) -> str:
        """numpy dtype of the reader's array."""
        return {"uint64": "int64", "uint32": "int64", "bool": "bool", "bools": "bool"}.get(
            self.kind, "float64"
        )

    def proto_line(self) -> str:
        shape = f"({self.width}) " if self.kind not in SCALAR_KINDS else ""
        return f"{PROTO_TYPES[self.kind]} {self.name} = {self.number};  // {shape}{self.doc}"


J = 14  # arm joints, teleop_data.robot.ARM_JOINTS order
LINK_WIDTH = 5  # TickRecord.link: age s, states, bad CRCs, weight, drops

TICK_FIELDS: tuple[TickField, ...] = (
    TickField(1, "sim_time", "double", "s, control time at the start of the tick", source="t"),
    TickField(2, "tick", "uint64", "0-based tick index within the episode"),
    TickField(
        3,
        "episode",
        "uint32",
        "episode index in the output folder",
        source="spec.episode",
        column="",
    ),
    TickField(4, "q", "doubles", "true joint positions after the tick, rad", J),
    TickField(5, "qd", "doubles", "true joint velocities after the tick, rad/s", J),
    TickField(6, "tau", "doubles", "mean motor torque during the tick, N·m", J),
    TickField(7, "q_command", "doubles", "joint targets sent to the PD (after safety), rad", J),
    TickField(8, "tau_ff", "doubles", "feed-forward torques sent to the PD, N·m", J),
    TickField(9, "engaged", "bools", "clutch engaged per arm", 2),
    TickField(10, "grippers", "doubles", "gripper closure commands in [0, 1]", 2),
    TickField(11, "held", "bools", "safety holds per arm", 2),
    TickField(
        12, "observation_vr", "doubles", "observation.vr, torso frame, wxyz", VR_DIM, "obs.vr", "vr"
    ),
    TickField(
        13,
        "observation_state",
        "doubles",
        "observation.state (before the tick)",
        STATE_DIM,
        "obs.state",
        "state",
    ),
    TickField(14, "observation_task", "doubles", "observation.task", TASK_DIM, "obs.task", "task"),
    TickField(
        15,
        "observation_environment_state",
        "doubles",
        "observation.environment_state",
        ENV_STATE_DIM,
        "obs.environment_state",
        "env",
    ),
    TickField(16, "target", "poses", "accepted hand targets (IK input), torso frame", 2),
    TickField(17, "hand", "poses", "true palm poses after the tick, torso frame", 2),
    TickField(18, "success", "bool", "the task's success detector (latched once it held)"),
    TickField(
        19, "frames", "uint32", "controller frames that arrived during this tick", source="n_frames"
    ),
    TickField(
        20,
        "expert_q_command",
        "doubles",
        "DAgger label: the expert's joint targets for this state, rad; absent without expert",
        J,
        optional=True,
    ),
    TickField(
        21,
        "expert_tau_ff",
        "doubles",
        "DAgger label: the expert's feed-forward torques, N·m; absent without expert",
        J,
        optional=True,
    ),
    TickField(
        22,
        "link",
        "doubles",
        "robot over DDS: newest rt/lowstate age at the command (s), states received, states "
        "with a bad CRC, the arm_sdk weight sent, states missed (gaps in their tick); absent "
        "in sim",
        LINK_WIDTH,
        column="",
        optional=True,
    ),
)
"""Every ``ControlTick`` field, in field-number order."""

LABEL_FIELDS = ("expert_q_command", "expert_tau_ff")
"""The optional fields of a session with DAgger labels."""
LINK_FIELDS = ("link",)
"""The optional fields of a session that drives a robot over DDS."""


@dataclass(frozen=True)
class TickSchema:
    """A table of :class:`TickField` (in field-number order) and the views of it that the
    consumers use; :func:`message_class` gives its protobuf class."""

    fields: tuple[TickField, ...]

    def __post_init__(self) -> None:
        numbers = [f.number for f in self.fields]
        names = [f.name for f in self.fields]
        if numbers != sorted(set(numbers)):
            raise ValueError(f"TickSchema: field numbers must be unique and sorted, got {numbers}")
        if len(set(names)) != len(names):
            raise ValueError(f"TickSchema: field names must be unique, got {names}")

    def without_optional(self) -> TickSchema:
        """This table less its optional fields: what a recording without them packs (their
        presence costs the control loop ~1 µs a tick, so a session without an expert does not
        carry them at all)."""
        return replace(self, fields=tuple(f for f in self.fields if not f.optional))

    def with_optional(self, names: tuple[str, ...]) -> TickSchema:
        """This table with only the optional fields ``names`` (a session packs and writes the
        optional fields it fills, no others)."""
        unknown = set(names) - {f.name for f in self.optional}
        if unknown:
            raise KeyError(f"not optional tick fields: {sorted(unknown)}")
        return replace(
            self, fields=tuple(f for f in self.fields if not f.optional or f.name in names)
        )

    def with_field(self, f: TickField) -> TickSchema:
        """This table plus ``f`` (for tests of what a new field reaches)."""
        return replace(self, fields=tuple(sorted((*self.fields, f), key=lambda x: x.number)))

    @cached_property
    def scalars(self) -> tuple[TickField, ...]:
        return tuple(f for f in self.fields if f.kind in SCALAR_KINDS)

    @cached_property
    def doubles(self) -> tuple[TickField, ...]:
        """Float vectors, the optional ones included."""
        return tuple(f for f in self.fields if f.kind == "doubles")

    @cached_property
    def bools(self) -> tuple[TickField, ...]:
        return tuple(f for f in self.fields if f.kind == "bools")

    @cached_property
    def poses(self) -> tuple[TickField, ...]:
        return tuple(f for f in self.fields if f.kind == "poses")

    @cached_property
    def optional(self) -> tuple[TickField, ...]:
        """Optional vectors, in the order of their presence bits (bit i: ``optional[i]``)."""
        return tuple(f for f in self.fields if f.optional)

    @cached_property
    def vectors(self) -> tuple[TickField, ...]:
        return tuple(f for f in self.fields if f.kind in VECTOR_KINDS)

    def field(self, name: str) -> TickField:
        for f in self.fields:
            if f.name == name:
                return f
        raise KeyError(f"no tick field {name!r}; fields: {', '.join(x.name for x in self.fields)}")

    def proto_message(self, name: str = "ControlTick") -> str:
        """The ``.proto`` text of the message (what ``generate`` writes into teleop.proto)."""
        body = "".join(f"  {f.proto_line()}\n" for f in self.fields)
        return f"message {name} {{\n{body}}}\n"

    def descriptor_proto(self, name: str = "ControlTick"):
        """A ``DescriptorProto`` of the message (for building a class without protoc)."""
        d = descriptor_pb2.DescriptorProto(name=name)
        fdp = descriptor_pb2.FieldDescriptorProto
        types = {
            "double": fdp.TYPE_DOUBLE,
            "doubles": fdp.TYPE_DOUBLE,
            "uint64": fdp.TYPE_UINT64,
            "uint32": fdp.TYPE_UINT32,
            "bool": fdp.TYPE_BOOL,
            "bools": fdp.TYPE_BOOL,
            "poses": fdp.TYPE_MESSAGE,
        }
        for f in self.fields:
            x = d.field.add(name=f.name, number=f.number, type=types[f.kind])
            x.label = fdp.LABEL_OPTIONAL if f.kind in SCALAR_KINDS else fdp.LABEL_REPEATED
            if f.kind == "poses":
                x.type_name = ".teleop.v1.Pose"
        return d


CONTROL_TICK = TickSchema(TICK_FIELDS)
"""The table of ``teleop.v1.ControlTick`` as recorded now."""


def message_class(schema: TickSchema = CONTROL_TICK):
    """The protobuf class of ``schema``: the generated ``ControlTick`` for :data:`CONTROL_TICK`,
    else one built from the table (same package, so ``Pose`` resolves; one class per table)."""
    from teleop_data.schemas.teleop.v1 import teleop_pb2 as v1

    if schema is CONTROL_TICK or set(schema.fields) <= set(CONTROL_TICK.fields):
        return v1.ControlTick  # it has every field of the table
    return _built_class(schema.fields)


@lru_cache(maxsize=8)
def _built_class(fields: tuple[TickField, ...]):
    """A ``ControlTick``-like class for ``fields`` in its own descriptor pool (tests of a
    table with a field the generated class does not have yet)."""
    from teleop_data.schemas.teleop.v1 import teleop_pb2 as v1

    schema = TickSchema(fields)
    pool = descriptor_pool.DescriptorPool()
    base = descriptor_pb2.FileDescriptorProto()
    v1.DESCRIPTOR.CopyToProto(base)
    name = f"ControlTickExt{abs(hash(schema.fields)) % 10**8}"
    fdp = descriptor_pb2.FileDescriptorProto(
        name=f"teleop/v1/{name.lower()}.proto", package="teleop.v1", syntax="proto3"
    )
    fdp.dependency.append(base.name)
    fdp.message_type.add().CopyFrom(schema.descriptor_proto(name))
    pool.Add(base)
    pool.Add(fdp)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(f"teleop.v1.{name}"))


__all__ = ["CONTROL_TICK", "KINDS", "TICK_FIELDS", "TickField", "TickSchema", "message_class"]
