from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Vec3(_message.Message):
    __slots__ = ("x", "y", "z")
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    Z_FIELD_NUMBER: _ClassVar[int]
    x: float
    y: float
    z: float
    def __init__(self, x: _Optional[float] = ..., y: _Optional[float] = ..., z: _Optional[float] = ...) -> None: ...

class Quat(_message.Message):
    __slots__ = ("x", "y", "z", "w")
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    Z_FIELD_NUMBER: _ClassVar[int]
    W_FIELD_NUMBER: _ClassVar[int]
    x: float
    y: float
    z: float
    w: float
    def __init__(self, x: _Optional[float] = ..., y: _Optional[float] = ..., z: _Optional[float] = ..., w: _Optional[float] = ...) -> None: ...

class Pose(_message.Message):
    __slots__ = ("position", "orientation")
    POSITION_FIELD_NUMBER: _ClassVar[int]
    ORIENTATION_FIELD_NUMBER: _ClassVar[int]
    position: Vec3
    orientation: Quat
    def __init__(self, position: _Optional[_Union[Vec3, _Mapping]] = ..., orientation: _Optional[_Union[Quat, _Mapping]] = ...) -> None: ...

class ControlTick(_message.Message):
    __slots__ = ("sim_time", "tick", "episode", "q", "qd", "tau", "q_command", "tau_ff", "engaged", "grippers", "held", "observation_vr", "observation_state", "observation_task", "observation_environment_state", "target", "hand", "success", "frames", "expert_q_command", "expert_tau_ff", "link")
    SIM_TIME_FIELD_NUMBER: _ClassVar[int]
    TICK_FIELD_NUMBER: _ClassVar[int]
    EPISODE_FIELD_NUMBER: _ClassVar[int]
    Q_FIELD_NUMBER: _ClassVar[int]
    QD_FIELD_NUMBER: _ClassVar[int]
    TAU_FIELD_NUMBER: _ClassVar[int]
    Q_COMMAND_FIELD_NUMBER: _ClassVar[int]
    TAU_FF_FIELD_NUMBER: _ClassVar[int]
    ENGAGED_FIELD_NUMBER: _ClassVar[int]
    GRIPPERS_FIELD_NUMBER: _ClassVar[int]
    HELD_FIELD_NUMBER: _ClassVar[int]
    OBSERVATION_VR_FIELD_NUMBER: _ClassVar[int]
    OBSERVATION_STATE_FIELD_NUMBER: _ClassVar[int]
    OBSERVATION_TASK_FIELD_NUMBER: _ClassVar[int]
    OBSERVATION_ENVIRONMENT_STATE_FIELD_NUMBER: _ClassVar[int]
    TARGET_FIELD_NUMBER: _ClassVar[int]
    HAND_FIELD_NUMBER: _ClassVar[int]
    SUCCESS_FIELD_NUMBER: _ClassVar[int]
    FRAMES_FIELD_NUMBER: _ClassVar[int]
    EXPERT_Q_COMMAND_FIELD_NUMBER: _ClassVar[int]
    EXPERT_TAU_FF_FIELD_NUMBER: _ClassVar[int]
    LINK_FIELD_NUMBER: _ClassVar[int]
    sim_time: float
    tick: int
    episode: int
    q: _containers.RepeatedScalarFieldContainer[float]
    qd: _containers.RepeatedScalarFieldContainer[float]
    tau: _containers.RepeatedScalarFieldContainer[float]
    q_command: _containers.RepeatedScalarFieldContainer[float]
    tau_ff: _containers.RepeatedScalarFieldContainer[float]
    engaged: _containers.RepeatedScalarFieldContainer[bool]
    grippers: _containers.RepeatedScalarFieldContainer[float]
    held: _containers.RepeatedScalarFieldContainer[bool]
    observation_vr: _containers.RepeatedScalarFieldContainer[float]
    observation_state: _containers.RepeatedScalarFieldContainer[float]
    observation_task: _containers.RepeatedScalarFieldContainer[float]
    observation_environment_state: _containers.RepeatedScalarFieldContainer[float]
    target: _containers.RepeatedCompositeFieldContainer[Pose]
    hand: _containers.RepeatedCompositeFieldContainer[Pose]
    success: bool
    frames: int
    expert_q_command: _containers.RepeatedScalarFieldContainer[float]
    expert_tau_ff: _containers.RepeatedScalarFieldContainer[float]
    link: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, sim_time: _Optional[float] = ..., tick: _Optional[int] = ..., episode: _Optional[int] = ..., q: _Optional[_Iterable[float]] = ..., qd: _Optional[_Iterable[float]] = ..., tau: _Optional[_Iterable[float]] = ..., q_command: _Optional[_Iterable[float]] = ..., tau_ff: _Optional[_Iterable[float]] = ..., engaged: _Optional[_Iterable[bool]] = ..., grippers: _Optional[_Iterable[float]] = ..., held: _Optional[_Iterable[bool]] = ..., observation_vr: _Optional[_Iterable[float]] = ..., observation_state: _Optional[_Iterable[float]] = ..., observation_task: _Optional[_Iterable[float]] = ..., observation_environment_state: _Optional[_Iterable[float]] = ..., target: _Optional[_Iterable[_Union[Pose, _Mapping]]] = ..., hand: _Optional[_Iterable[_Union[Pose, _Mapping]]] = ..., success: _Optional[bool] = ..., frames: _Optional[int] = ..., expert_q_command: _Optional[_Iterable[float]] = ..., expert_tau_ff: _Optional[_Iterable[float]] = ..., link: _Optional[_Iterable[float]] = ...) -> None: ...

class Command(_message.Message):
    __slots__ = ("sim_time", "tick", "controller", "q_target", "tau_ff", "q_command", "tau_ff_command", "grippers", "held")
    SIM_TIME_FIELD_NUMBER: _ClassVar[int]
    TICK_FIELD_NUMBER: _ClassVar[int]
    CONTROLLER_FIELD_NUMBER: _ClassVar[int]
    Q_TARGET_FIELD_NUMBER: _ClassVar[int]
    TAU_FF_FIELD_NUMBER: _ClassVar[int]
    Q_COMMAND_FIELD_NUMBER: _ClassVar[int]
    TAU_FF_COMMAND_FIELD_NUMBER: _ClassVar[int]
    GRIPPERS_FIELD_NUMBER: _ClassVar[int]
    HELD_FIELD_NUMBER: _ClassVar[int]
    sim_time: float
    tick: int
    controller: str
    q_target: _containers.RepeatedScalarFieldContainer[float]
    tau_ff: _containers.RepeatedScalarFieldContainer[float]
    q_command: _containers.RepeatedScalarFieldContainer[float]
    tau_ff_command: _containers.RepeatedScalarFieldContainer[float]
    grippers: _containers.RepeatedScalarFieldContainer[float]
    held: _containers.RepeatedScalarFieldContainer[bool]
    def __init__(self, sim_time: _Optional[float] = ..., tick: _Optional[int] = ..., controller: _Optional[str] = ..., q_target: _Optional[_Iterable[float]] = ..., tau_ff: _Optional[_Iterable[float]] = ..., q_command: _Optional[_Iterable[float]] = ..., tau_ff_command: _Optional[_Iterable[float]] = ..., grippers: _Optional[_Iterable[float]] = ..., held: _Optional[_Iterable[bool]] = ...) -> None: ...

class MujocoState(_message.Message):
    __slots__ = ("sim_time", "tick", "spec", "state", "mj_time", "nq", "nv", "na")
    SIM_TIME_FIELD_NUMBER: _ClassVar[int]
    TICK_FIELD_NUMBER: _ClassVar[int]
    SPEC_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    MJ_TIME_FIELD_NUMBER: _ClassVar[int]
    NQ_FIELD_NUMBER: _ClassVar[int]
    NV_FIELD_NUMBER: _ClassVar[int]
    NA_FIELD_NUMBER: _ClassVar[int]
    sim_time: float
    tick: int
    spec: int
    state: _containers.RepeatedScalarFieldContainer[float]
    mj_time: float
    nq: int
    nv: int
    na: int
    def __init__(self, sim_time: _Optional[float] = ..., tick: _Optional[int] = ..., spec: _Optional[int] = ..., state: _Optional[_Iterable[float]] = ..., mj_time: _Optional[float] = ..., nq: _Optional[int] = ..., nv: _Optional[int] = ..., na: _Optional[int] = ...) -> None: ...

class PalmWrench(_message.Message):
    __slots__ = ("name", "point", "force", "torque")
    NAME_FIELD_NUMBER: _ClassVar[int]
    POINT_FIELD_NUMBER: _ClassVar[int]
    FORCE_FIELD_NUMBER: _ClassVar[int]
    TORQUE_FIELD_NUMBER: _ClassVar[int]
    name: str
    point: Vec3
    force: Vec3
    torque: Vec3
    def __init__(self, name: _Optional[str] = ..., point: _Optional[_Union[Vec3, _Mapping]] = ..., force: _Optional[_Union[Vec3, _Mapping]] = ..., torque: _Optional[_Union[Vec3, _Mapping]] = ...) -> None: ...

class Wrench(_message.Message):
    __slots__ = ("sim_time", "tick", "palms")
    SIM_TIME_FIELD_NUMBER: _ClassVar[int]
    TICK_FIELD_NUMBER: _ClassVar[int]
    PALMS_FIELD_NUMBER: _ClassVar[int]
    sim_time: float
    tick: int
    palms: _containers.RepeatedCompositeFieldContainer[PalmWrench]
    def __init__(self, sim_time: _Optional[float] = ..., tick: _Optional[int] = ..., palms: _Optional[_Iterable[_Union[PalmWrench, _Mapping]]] = ...) -> None: ...

class HandState(_message.Message):
    __slots__ = ("position", "orientation", "grip", "trigger", "buttons", "tracked", "emulated_position")
    POSITION_FIELD_NUMBER: _ClassVar[int]
    ORIENTATION_FIELD_NUMBER: _ClassVar[int]
    GRIP_FIELD_NUMBER: _ClassVar[int]
    TRIGGER_FIELD_NUMBER: _ClassVar[int]
    BUTTONS_FIELD_NUMBER: _ClassVar[int]
    TRACKED_FIELD_NUMBER: _ClassVar[int]
    EMULATED_POSITION_FIELD_NUMBER: _ClassVar[int]
    position: Vec3
    orientation: Quat
    grip: float
    trigger: float
    buttons: _containers.RepeatedScalarFieldContainer[str]
    tracked: bool
    emulated_position: bool
    def __init__(self, position: _Optional[_Union[Vec3, _Mapping]] = ..., orientation: _Optional[_Union[Quat, _Mapping]] = ..., grip: _Optional[float] = ..., trigger: _Optional[float] = ..., buttons: _Optional[_Iterable[str]] = ..., tracked: _Optional[bool] = ..., emulated_position: _Optional[bool] = ...) -> None: ...

class ControllerInput(_message.Message):
    __slots__ = ("device_time", "seq", "receipt_time", "left", "right")
    DEVICE_TIME_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    RECEIPT_TIME_FIELD_NUMBER: _ClassVar[int]
    LEFT_FIELD_NUMBER: _ClassVar[int]
    RIGHT_FIELD_NUMBER: _ClassVar[int]
    device_time: float
    seq: int
    receipt_time: float
    left: HandState
    right: HandState
    def __init__(self, device_time: _Optional[float] = ..., seq: _Optional[int] = ..., receipt_time: _Optional[float] = ..., left: _Optional[_Union[HandState, _Mapping]] = ..., right: _Optional[_Union[HandState, _Mapping]] = ...) -> None: ...

class EpisodeEvent(_message.Message):
    __slots__ = ("type", "sim_time", "tick", "episode", "detail", "source")
    class Type(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        TYPE_UNSPECIFIED: _ClassVar[EpisodeEvent.Type]
        START: _ClassVar[EpisodeEvent.Type]
        SAVE: _ClassVar[EpisodeEvent.Type]
        DISCARD: _ClassVar[EpisodeEvent.Type]
        MARK_SUCCESS: _ClassVar[EpisodeEvent.Type]
        MARK_FAIL: _ClassVar[EpisodeEvent.Type]
        SUCCESS_DETECTED: _ClassVar[EpisodeEvent.Type]
        TIMEOUT: _ClassVar[EpisodeEvent.Type]
        INTERRUPTED: _ClassVar[EpisodeEvent.Type]
        RECOVERED: _ClassVar[EpisodeEvent.Type]
        END: _ClassVar[EpisodeEvent.Type]
    TYPE_UNSPECIFIED: EpisodeEvent.Type
    START: EpisodeEvent.Type
    SAVE: EpisodeEvent.Type
    DISCARD: EpisodeEvent.Type
    MARK_SUCCESS: EpisodeEvent.Type
    MARK_FAIL: EpisodeEvent.Type
    SUCCESS_DETECTED: EpisodeEvent.Type
    TIMEOUT: EpisodeEvent.Type
    INTERRUPTED: EpisodeEvent.Type
    RECOVERED: EpisodeEvent.Type
    END: EpisodeEvent.Type
    TYPE_FIELD_NUMBER: _ClassVar[int]
    SIM_TIME_FIELD_NUMBER: _ClassVar[int]
    TICK_FIELD_NUMBER: _ClassVar[int]
    EPISODE_FIELD_NUMBER: _ClassVar[int]
    DETAIL_FIELD_NUMBER: _ClassVar[int]
    SOURCE_FIELD_NUMBER: _ClassVar[int]
    type: EpisodeEvent.Type
    sim_time: float
    tick: int
    episode: int
    detail: str
    source: str
    def __init__(self, type: _Optional[_Union[EpisodeEvent.Type, str]] = ..., sim_time: _Optional[float] = ..., tick: _Optional[int] = ..., episode: _Optional[int] = ..., detail: _Optional[str] = ..., source: _Optional[str] = ...) -> None: ...

class SafetyEvent(_message.Message):
    __slots__ = ("sim_time", "tick", "held", "reasons")
    SIM_TIME_FIELD_NUMBER: _ClassVar[int]
    TICK_FIELD_NUMBER: _ClassVar[int]
    HELD_FIELD_NUMBER: _ClassVar[int]
    REASONS_FIELD_NUMBER: _ClassVar[int]
    sim_time: float
    tick: int
    held: _containers.RepeatedScalarFieldContainer[bool]
    reasons: _containers.RepeatedScalarFieldContainer[str]
    def __init__(self, sim_time: _Optional[float] = ..., tick: _Optional[int] = ..., held: _Optional[_Iterable[bool]] = ..., reasons: _Optional[_Iterable[str]] = ...) -> None: ...

class RecorderHealth(_message.Message):
    __slots__ = ("sim_time", "queue_depth", "queue_capacity", "max_queue_depth", "dropped", "enqueued", "messages_written", "bytes_written", "flushes", "writer_lag_s")
    SIM_TIME_FIELD_NUMBER: _ClassVar[int]
    QUEUE_DEPTH_FIELD_NUMBER: _ClassVar[int]
    QUEUE_CAPACITY_FIELD_NUMBER: _ClassVar[int]
    MAX_QUEUE_DEPTH_FIELD_NUMBER: _ClassVar[int]
    DROPPED_FIELD_NUMBER: _ClassVar[int]
    ENQUEUED_FIELD_NUMBER: _ClassVar[int]
    MESSAGES_WRITTEN_FIELD_NUMBER: _ClassVar[int]
    BYTES_WRITTEN_FIELD_NUMBER: _ClassVar[int]
    FLUSHES_FIELD_NUMBER: _ClassVar[int]
    WRITER_LAG_S_FIELD_NUMBER: _ClassVar[int]
    sim_time: float
    queue_depth: int
    queue_capacity: int
    max_queue_depth: int
    dropped: int
    enqueued: int
    messages_written: int
    bytes_written: int
    flushes: int
    writer_lag_s: float
    def __init__(self, sim_time: _Optional[float] = ..., queue_depth: _Optional[int] = ..., queue_capacity: _Optional[int] = ..., max_queue_depth: _Optional[int] = ..., dropped: _Optional[int] = ..., enqueued: _Optional[int] = ..., messages_written: _Optional[int] = ..., bytes_written: _Optional[int] = ..., flushes: _Optional[int] = ..., writer_lag_s: _Optional[float] = ...) -> None: ...
