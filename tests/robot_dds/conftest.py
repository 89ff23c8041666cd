"""DDS tests run on loopback only, each on its own DDS domain (never 0)."""

from __future__ import annotations

import os
import zlib

import pytest

from teleop_data.robot_dds.transport import DdsConfig

LOOPBACK_URI = (
    "<CycloneDDS><Domain Id='any'><General><Interfaces><NetworkInterface name='lo'/>"
    "</Interfaces><AllowMulticast>false</AllowMulticast></General><Discovery>"
    "<ParticipantIndex>auto</ParticipantIndex><Peers><Peer Address='127.0.0.1'/></Peers>"
    "</Discovery></Domain></CycloneDDS>"
)


@pytest.fixture(autouse=True)
def loopback_only(monkeypatch: pytest.MonkeyPatch) -> None:
    """Any participant made without an explicit interface stays on loopback too."""
    monkeypatch.setenv("CYCLONEDDS_URI", LOOPBACK_URI)


@pytest.fixture
def dds(request: pytest.FixtureRequest) -> DdsConfig:
    """A loopback DdsConfig on a domain picked from the test's id and the process id, so
    tests (and parallel runs) do not hear each other; 1..200, never 0 (a real G1's)."""
    key = f"{request.node.nodeid}:{os.getpid()}".encode()
    return DdsConfig(domain=1 + zlib.crc32(key) % 200, interface="lo")
