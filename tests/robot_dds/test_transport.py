"""DdsConfig, the per-process domain registry, and a raw round trip over loopback."""

from __future__ import annotations

import time

import numpy as np
import pytest

from teleop_data.robot_dds.codec import MotorArrays, decode_command, encode_command
from teleop_data.robot_dds.idl import LowCmd_
from teleop_data.robot_dds.transport import DdsConfig, Inbox, RawWriter, participant


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"domain": 233}, "domain must be an integer in 0..232, got 233"),
        ({"domain": True}, "domain must be an integer"),
        ({"interface": "<lo>"}, "interface must be an interface name or address"),
        ({"interface": ""}, "interface must be an interface name or address"),
    ],
)
def test_config_errors_name_the_field_and_value(kw: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        DdsConfig(**kw)


def test_xml_per_interface_kind() -> None:
    assert DdsConfig().xml() is None
    lo = DdsConfig(interface="lo").xml()
    assert 'name="lo"' in lo and "<AllowMulticast>false</AllowMulticast>" in lo
    assert 'address="127.0.0.1"' in DdsConfig(interface="127.0.0.1").xml()
    eth = DdsConfig(interface="enp3s0").xml()
    assert 'name="enp3s0"' in eth and "AllowMulticast" not in eth
    assert 'address="192.168.123.99"' in DdsConfig(interface="192.168.123.99").xml()


def test_one_interface_per_domain_in_a_process(dds) -> None:
    participant(dds)
    with pytest.raises(ValueError, match="already runs in this process on another interface"):
        participant(DdsConfig(domain=dds.domain, interface="127.0.0.1"))


def test_raw_round_trip_counts_and_checks_crcs(dds) -> None:
    part = participant(dds)
    inbox = Inbox(part, "rt/test_cmd", LowCmd_)
    writer = RawWriter(part, "rt/test_cmd", LowCmd_)
    try:
        m = MotorArrays.zeros()
        m.q[:] = np.linspace(-1.0, 1.0, 35)
        good = encode_command(m)
        bad = good[:-4] + bytes(4)  # the CRC zeroed
        end = time.monotonic() + 5.0
        while inbox.count == 0 and time.monotonic() < end:  # discovery, then delivery
            writer.write(good)
            time.sleep(0.02)
        n = inbox.count
        writer.write(bad)
        while inbox.count == n and time.monotonic() < end:
            time.sleep(0.005)
        got = inbox.latest()
        assert got is not None and not got.crc_ok and inbox.bad_crc == 1
        back, ok = decode_command(got.raw)
        assert not ok
        np.testing.assert_allclose(back.q, m.q, atol=1e-6)  # float32 on the wire
    finally:
        inbox.close()
