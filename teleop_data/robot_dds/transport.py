"""CycloneDDS plumbing: a domain on a chosen interface, a raw writer, and an inbox thread.

Messages travel as wire bytes (:mod:`teleop_data.robot_dds.codec`): the topic still carries
the ``unitree_hg`` type (name and XTypes information from :mod:`teleop_data.robot_dds.idl`),
so peers that use Unitree's own types match it; only the Python (de)serialiser is bypassed.

:class:`Inbox` takes every sample of its topic on a daemon thread as it arrives (a WaitSet,
which blocks in C without the GIL) and keeps the newest with its local arrival time, the count
of samples and of bad CRCs: the watchdog's age is local monotonic time since the newest
arrival, so it needs no clock agreement with the robot.
"""

from __future__ import annotations

import ipaddress
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from cyclonedds._clayer import ddspy_take, ddspy_write, ddspy_write_ts
from cyclonedds.core import Policy, Qos, ReadCondition, SampleState, WaitSet
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration

from teleop_data.robot_dds.codec import wire_crc_ok

ARM_SDK_TOPIC = "rt/arm_sdk"
LOWSTATE_TOPIC = "rt/lowstate"
MAX_DOMAIN_ID = 232
"""The DDS specification's largest domain id for the default port mapping."""

_LOOPBACK_XML = (
    '<CycloneDDS><Domain Id="any"><General><Interfaces><NetworkInterface {attr}="{iface}"/>'
    "</Interfaces><AllowMulticast>false</AllowMulticast></General><Discovery>"
    "<ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>32"
    '</MaxAutoParticipantIndex><Peers><Peer Address="127.0.0.1"/></Peers></Discovery>'
    "</Domain></CycloneDDS>"
)
"""Loopback has no multicast: unicast discovery to 127.0.0.1, up to 32 participants."""
_INTERFACE_XML = """<CycloneDDS><Domain Id="any"><General><Interfaces>
<NetworkInterface {attr}="{iface}" priority="default" multicast="default"/></Interfaces>
</General></Domain></CycloneDDS>"""


def is_loopback(interface: str) -> bool:
    """Whether ``interface`` (a name or an address) is the loopback interface."""
    if interface == "lo":
        return True
    try:
        return ipaddress.ip_address(interface).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class DdsConfig:
    """Where the DDS traffic goes: ``domain`` id (the G1 uses 0) and the network
    ``interface`` facing the robot, by name (``enp3s0``) or address; ``lo`` / ``127.0.0.1``
    runs on loopback with unicast discovery (no multicast there). ``None`` leaves it to
    CycloneDDS (its ``CYCLONEDDS_URI`` or its own choice)."""

    domain: int = 0
    interface: str | None = None

    def __post_init__(self) -> None:
        d = self.domain
        if isinstance(d, bool) or not isinstance(d, int) or not 0 <= d <= MAX_DOMAIN_ID:
            raise ValueError(
                f"DdsConfig.domain must be an integer in 0..{MAX_DOMAIN_ID}, got {d!r}"
            )
        i = self.interface
        if i is not None and (not isinstance(i, str) or not i or any(c in i for c in "<>\"'& ")):
            raise ValueError(
                f"DdsConfig.interface must be an interface name or address such as enp3s0 or "
                f"192.168.123.99, got {i!r}"
            )

    def xml(self) -> str | None:
        """The CycloneDDS configuration for ``interface`` (None: CycloneDDS's own)."""
        i = self.interface
        if i is None:
            return None
        try:
            ipaddress.ip_address(i)
            attr = "address"
        except ValueError:
            attr = "name"
        template = _LOOPBACK_XML if is_loopback(i) else _INTERFACE_XML
        return template.format(attr=attr, iface=i)


_domains: dict[int, tuple[Domain, str | None]] = {}
_domains_lock = threading.Lock()


def participant(config: DdsConfig) -> DomainParticipant:
    """A participant in ``config.domain``; the domain is created once per process with the
    first configuration asked for it (a second, different one is refused)."""
    with _domains_lock:
        have = _domains.get(config.domain)
        xml = config.xml()
        if have is None:
            _domains[config.domain] = (Domain(config.domain, xml) if xml else None, xml)
        elif have[1] != xml:
            raise ValueError(
                f"DDS domain {config.domain} already runs in this process on another interface "
                f"({config.interface!r} asked): use one interface per domain"
            )
    return DomainParticipant(config.domain)


class RawWriter:
    """Writes wire bytes of ``idl_type`` on ``topic``."""

    def __init__(self, part: DomainParticipant, topic: str, idl_type: type) -> None:
        self.topic = Topic(part, topic, idl_type)
        self.writer = DataWriter(part, self.topic)
        self.sent = 0

    def write(self, raw: bytes, source_ns: int | None = None) -> None:
        """Write ``raw``; ``source_ns`` (Unix ns) sets the sample's source timestamp (default:
        now), e.g. the moment the command was made, for an end-to-end latency on one clock."""
        if source_ns is None:
            ret = ddspy_write(self.writer._ref, raw)
        else:
            ret = ddspy_write_ts(self.writer._ref, raw, int(source_ns))
        if ret < 0:
            raise OSError(f"DDS write on {self.topic.name} failed with return code {ret}")
        self.sent += 1


@dataclass
class Received:
    """The newest sample of an :class:`Inbox`: wire bytes, CRC check, local arrival
    (``time.monotonic()`` s), the writer's source time (Unix ns) and its running number."""

    raw: bytes
    crc_ok: bool
    arrived: float
    source_ns: int
    seq: int


class Inbox:
    """Takes every sample on ``topic`` on a daemon thread; :meth:`latest` is the newest.

    ``check(raw)`` tells a good sample (default: the ``unitree_hg`` CRC); ``on_sample``, when
    given, is called on the inbox thread with every sample as it arrives (in order, the lock
    released), e.g. to count gaps or to take a command at once."""

    def __init__(
        self,
        part: DomainParticipant,
        topic: str,
        idl_type: type,
        check: Callable[[bytes], bool] = wire_crc_ok,
        on_sample: Callable[[Received], None] | None = None,
    ) -> None:
        self.topic = Topic(part, topic, idl_type)
        self._check, self._on_sample = check, on_sample
        qos = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(8))
        self.reader = DataReader(part, self.topic, qos)
        self._cond = ReadCondition(self.reader, SampleState.NotRead)
        self._ws = WaitSet(part)
        self._ws.attach(self._cond)
        self._lock = threading.Lock()
        self._latest: Received | None = None
        self.count = 0
        self.bad_crc = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"inbox {topic}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            if self._ws.wait(duration(milliseconds=20)) == 0:
                continue
            got = ddspy_take(self.reader._ref, self._cond.mask, 8)
            if isinstance(got, int):
                continue
            now = time.monotonic()
            for data, info in got:
                if not info.valid_data:
                    continue
                ok = self._check(data)
                with self._lock:
                    self.count += 1
                    self.bad_crc += not ok
                    rec = Received(data, ok, now, info.source_timestamp, self.count)
                    self._latest = rec
                if self._on_sample is not None:
                    self._on_sample(rec)

    def latest(self) -> Received | None:
        """The newest sample so far (None before the first)."""
        with self._lock:
            return self._latest

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)


class Newest:
    """A reader of ``topic`` polled by its user, no thread: :meth:`take` is the newest sample
    (wire bytes) that came since the last take, or None. For topics whose every sample needs
    no look (the sim-only ``sim/scene``: only the newest matters at a tick)."""

    def __init__(self, part: DomainParticipant, topic: str, idl_type: type) -> None:
        self.topic = Topic(part, topic, idl_type)
        qos = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(1))
        self.reader = DataReader(part, self.topic, qos)
        self._cond = ReadCondition(self.reader, SampleState.NotRead)
        self.count = 0

    def take(self) -> bytes | None:
        got = ddspy_take(self.reader._ref, self._cond.mask, 4)
        if isinstance(got, int):
            return None
        raws = [data for data, info in got if info.valid_data]
        self.count += len(raws)
        return raws[-1] if raws else None
