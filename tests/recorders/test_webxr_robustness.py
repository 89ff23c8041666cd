"""The WebXR server against bad clients, with the real teleop loop behind it (no browser).

Each case drives the right arm first (grip engaged, controller moving), then misbehaves:
malformed JSON, an oversized message, NaN poses, a wrong token or origin, a flood, a client
that disconnects mid-episode. In every case the server keeps running, the loop keeps ticking,
nothing non-finite reaches the motors, and once the input stops both arms hold: the commands
stay at the last safe value.
"""

from __future__ import annotations

import json
import logging
import ssl
import time
import urllib.error
import urllib.request

import numpy as np
import pytest
from websockets.exceptions import InvalidMessage

from recorders.webxr import WebXRConfig, WebXRInput
from recorders.webxr.client import PageClient, frame, hand

HOME_R = np.array([0.2, 1.1, -0.35])  # right controller at the latch, WebXR (y up) m
HOME_L = np.array([-0.2, 1.1, -0.35])


@pytest.fixture(scope="module")
def rig():
    """One pick_place scene with IK+PD and gravity compensation (built once: ~1 s); plain IK+PD
    sags ~1.5 cm under gravity, which is the baseline's own tracking error, not the input's."""
    from teleop_data.controllers import make_controller
    from teleop_data.sim import TeleopSim

    logging.getLogger("teleop_data.safety").setLevel(logging.ERROR)
    return TeleopSim("pick_place"), make_controller("ik_gravity")


class Session:
    """A WebXRInput in front of a TeleopLoop; the test's client talks to it over TLS."""

    def __init__(self, rig, tmp_path, **cfg) -> None:
        from teleop_data.loop import TeleopLoop

        sim, ctrl = rig
        # lost_after_s: a busy 2-core machine can stall this process for a few 100 ms
        opts = {"wait_for_start": False, "jitter_delay_s": 0.0, "lost_after_s": 1.0, **cfg}
        config = WebXRConfig(port=0, cert_dir=tmp_path / "certs", **opts)
        self.source = WebXRInput(config, message=lambda s: None)
        self.source.start()
        self.loop = TeleopLoop(sim, ctrl, self.source)
        self.loop.reset(0)
        self.records: list = []
        self.t_ms = 0.0
        self._last_send = 0.0
        self.cafile = self.source.certificate.cert
        self.url = self.source.urls[-1]  # https://localhost:PORT/prefix/

    def client(self, **kw) -> PageClient:
        try:
            return PageClient(self.url, self.cafile, **kw).connect()
        except (OSError, InvalidMessage):
            # Seen twice in ~40 runs on the shared 2-core CI machine under load (a handshake
            # that never got its response); what these tests check starts after the connect.
            assert self.source.server.running
            return PageClient(self.url, self.cafile, **kw).connect()

    def frames_seen(self) -> int:
        return self.source.server.counts().get("frames", 0)

    def next_t(self) -> float:
        """Frame time, ms: the monotonic clock (the client answers pings with it too, as the
        page does with performance.now()), strictly increasing."""
        self.t_ms = max(self.t_ms + 0.01, time.monotonic() * 1000.0)
        return self.t_ms

    def send(self, c: PageClient, right_offset=(0.0, 0.0, 0.0), grip: float = 1.0) -> None:
        """One valid frame: right controller at HOME_R + offset (m) with ``grip``, at most
        120 a second (the ticks here run faster than real time; the server's rate limit is
        200 messages a second)."""
        wait = self._last_send + 1.0 / 120.0 - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        self._last_send = time.monotonic()
        self.next_t()
        r = hand(list(HOME_R + np.asarray(right_offset)), grip=grip)
        c.send_raw(frame(c.seq, self.t_ms, hand(list(HOME_L)), r))
        c.seq += 1

    def wait_frames(self, n: int, timeout: float = 5.0) -> None:
        deadline = time.monotonic() + timeout
        while self.frames_seen() < n:
            assert time.monotonic() < deadline, f"the server saw {self.frames_seen()} < {n} frames"
            time.sleep(0.002)

    def tick(self, n: int = 1) -> list:
        out = []
        for _ in range(n):
            rec = self.loop.tick()
            self.source.on_tick(rec)
            assert np.isfinite(rec.q_command).all() and np.isfinite(rec.tau_ff).all()
            out.append(rec)
        self.records += out
        return out

    def drive(self, c: PageClient, ticks: int, move=(0.0, 0.0, 0.0), grip: float = 1.0) -> list:
        """``ticks`` control ticks with one fresh frame each; the right controller moves by
        ``move`` m in total, linearly."""
        out = []
        for k in range(ticks):
            seen = self.frames_seen()
            self.send(c, np.asarray(move) * (k + 1) / ticks + self._offset, grip)
            self.wait_frames(seen + 1)
            out += self.tick()
        self._offset = self._offset + np.asarray(move)
        return out

    _offset = np.zeros(3)

    def engaged_and_moving(self, c: PageClient) -> None:
        self._offset = np.zeros(3)
        self.drive(c, 3, grip=0.0)
        recs = self.drive(c, 20, move=(0.0, 0.03, -0.05))  # up 3 cm, forward 5 cm
        assert recs[-1].engaged[1] and not recs[-1].held[1]
        assert self.source.haptics_sent[0] == ("right", "engage")

    def assert_holding(self, ticks: int = 10) -> None:
        """Without fresh input the watchdog holds both arms within 0.1 s; the commands then
        stay exactly at the last safe value while the loop keeps ticking."""
        recs = self.tick(8 + ticks)
        held = recs[8:]
        assert all(r.held.all() for r in held), [r.reasons for r in held]
        for a, b in zip(held, held[1:], strict=False):
            np.testing.assert_array_equal(a.q_command, b.q_command)

    def server_alive(self) -> None:
        """A new client still connects, and its frames arrive."""
        assert self.source.server.running
        with self.client() as c2:
            seen = self.frames_seen()
            self.send(c2, grip=0.0)
            self.wait_frames(seen + 1)

    def close(self) -> None:
        self.source.close()


@pytest.fixture
def session(rig, tmp_path):
    s = Session(rig, tmp_path)
    yield s
    s.close()


def test_a_good_client_drives_the_arm(session) -> None:
    with session.client() as c:
        session.engaged_and_moving(c)
        before = session.records[3].hand_pos[1]
        session.drive(c, 25)  # hold still: the hand settles on the target
        moved = session.records[-1].hand_pos[1] - before
    # WebXR (up 3 cm, forward 5 cm) is robot (x forward 5 cm, z up 3 cm)
    np.testing.assert_allclose(moved, [0.05, 0.0, 0.03], atol=0.01)
    assert session.source.dropped() == 0


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        ("{not json", "bad_json"),
        ('{"type": "frame", "seq": 1}', "schema"),
        ('["frame"]', "schema"),
        ('{"type": "teleport"}', "unknown_type"),
        (b"\x00\x01binary", "binary"),
        ("x" * 5000, "oversized"),
    ],
)
def test_malformed_and_oversized_messages_are_dropped(session, payload, reason) -> None:
    with session.client() as c:
        session.engaged_and_moving(c)
        for _ in range(5):
            assert c.send_raw(payload)
        deadline = time.monotonic() + 5
        while session.source.counts().get(f"dropped.{reason}", 0) < 5:
            assert time.monotonic() < deadline, session.source.counts()
            time.sleep(0.005)
        session.assert_holding()
        # the same connection is still good
        session.drive(c, 3)
        assert c.close_code is None
    session.server_alive()


@pytest.mark.parametrize("bad", ["NaN", "Infinity", "-Infinity", "1e999"])
def test_nan_and_infinite_poses_are_dropped(session, bad) -> None:
    with session.client() as c:
        session.engaged_and_moving(c)
        good = json.loads(frame(c.seq, session.next_t(), hand(), hand(list(HOME_R), grip=1.0)))
        text = json.dumps(good).replace(f'"p": [{HOME_R[0]}', f'"p": [{bad}', 1)
        assert bad in text
        for _ in range(3):
            c.send_raw(text)
        deadline = time.monotonic() + 5
        while session.source.counts().get("dropped.nonfinite", 0) < 3:
            assert time.monotonic() < deadline, session.source.counts()
            time.sleep(0.005)
        session.assert_holding()
        for r in session.records:
            assert np.isfinite(r.target_pos).all() and np.isfinite(r.q_command).all()
    session.server_alive()


def test_tracked_hand_without_pose_and_bad_quaternion_are_dropped(session) -> None:
    with session.client() as c:
        session.engaged_and_moving(c)
        c.send_raw(frame(c.seq + 1, session.next_t(), hand(), hand(p=None, grip=1.0)))
        c.send_raw(frame(c.seq + 2, session.next_t(), hand(), hand(q=[0, 0, 0, 0], grip=1.0)))
        deadline = time.monotonic() + 5
        while session.source.dropped() < 2:
            assert time.monotonic() < deadline
            time.sleep(0.005)
        counts = session.source.counts()
        assert counts["dropped.schema"] == 1 and counts["dropped.bad_quaternion"] == 1
        session.assert_holding()


def test_a_message_beyond_the_hard_limit_closes_only_that_connection(session) -> None:
    with session.client() as c:
        session.engaged_and_moving(c)
        c.send_raw("x" * 100_000)
        # websockets' own limit: it closes with 1009 (message too big); a client still
        # writing the rest of its 100 kB may only see the stream end (1006)
        assert c.wait_closed() in (1009, 1006)
        session.assert_holding()
    session.server_alive()


def test_a_flood_is_rate_limited(session) -> None:
    with session.client() as c:
        session.engaged_and_moving(c)
        for _ in range(600):
            c.send_raw('{"type": "ping", "id": 1, "c": 0}')
        deadline = time.monotonic() + 5
        while session.source.counts().get("messages", 0) < 600 + 23:
            assert time.monotonic() < deadline, session.source.counts()
            time.sleep(0.01)
        assert session.source.counts().get("dropped.rate", 0) > 300
        time.sleep(0.3)  # the bucket refills
        session.drive(c, 3)
    session.server_alive()


def test_a_client_that_disconnects_mid_episode(session) -> None:
    c = session.client()
    session.engaged_and_moving(c)
    c.close()
    deadline = time.monotonic() + 5
    while session.source.connected:
        assert time.monotonic() < deadline
        time.sleep(0.005)
    recs = session.tick(1)
    # the source tells the loop the controllers are gone: the clutch lets go at once
    assert not recs[0].engaged.any()
    assert not recs[0].frames[-1].right.tracked
    session.assert_holding()
    # a reconnect is accepted: the page's clock starts again, the timeline still increases
    with session.client() as c2:
        session.drive(c2, 3, grip=0.0)  # grip must be released after a clutch-out
        recs = session.drive(c2, 10, move=(0.0, 0.0, -0.03))
        assert recs[-1].engaged[1] and not recs[-1].held.any()
    seqs = [f.seq for r in session.records for f in r.frames]
    times = [f.device_time for r in session.records for f in r.frames]
    assert seqs == sorted(set(seqs))
    assert all(b >= a for a, b in zip(times, times[1:], strict=False))


def test_a_newer_client_replaces_the_older_one(session) -> None:
    c1 = session.client()
    session.engaged_and_moving(c1)
    with session.client() as c2:
        assert c1.wait_closed() == 4000
        recs = session.tick(1)
        assert not recs[0].engaged.any()  # the takeover clutches out
        session.drive(c2, 3, grip=0.0)
        assert session.source.counts()["replaced"] == 1


def test_a_wrong_origin_is_refused(session) -> None:
    with session.client() as good:
        session.engaged_and_moving(good)
        bad = PageClient(session.url, session.cafile, origin="https://evil.example").connect()
        assert bad.wait_closed() == 1008 and "origin" in bad.close_reason
        assert session.source.counts()["rejected_origin"] == 1
        session.drive(good, 3)  # the driving client was not disturbed
    session.server_alive()


def test_a_wrong_token_is_refused(rig, tmp_path) -> None:
    s = Session(rig, tmp_path, require_token=True)
    try:
        token = s.source.server.token
        assert token and f"/{token}/" in s.url
        port = s.source.server.port
        ctx = ssl.create_default_context(cafile=str(s.cafile))
        near = token[:-1] + ("A" if token[-1] != "A" else "B")  # one character off
        for path in ("/", "/index.html", "/wrongtoken-wrongtoken/", f"/{near}/app.js"):
            with pytest.raises(urllib.error.HTTPError) as e:
                urllib.request.urlopen(f"https://localhost:{port}{path}", context=ctx, timeout=5)
            assert e.value.code == 403
        page = urllib.request.urlopen(s.url, context=ctx, timeout=5).read().decode()
        assert "app.js" in page
        bad = PageClient(f"https://localhost:{port}/not-the-token-at-all/", s.cafile).connect()
        assert bad.wait_closed() == 1008 and "token" in bad.close_reason
        assert s.source.counts()["rejected_token"] >= 5
        with s.client() as c:
            s.engaged_and_moving(c)
        s.assert_holding()
        s.server_alive()
    finally:
        s.close()


def test_a_tracking_gap_clutches_out(session) -> None:
    with session.client() as c:
        session.engaged_and_moving(c)
        time.sleep(1.2)  # > lost_after_s without a frame (the headset went to sleep)
        recs = session.tick(1)
        assert not recs[0].engaged.any() and session.source.lost_frames == 1
        session.assert_holding()
        # coming back with grip still pressed does not re-engage (lock-out until released)
        recs = session.drive(c, 3)
        assert not recs[-1].engaged[1]
        session.drive(c, 2, grip=0.0)
        assert session.drive(c, 2)[-1].engaged[1]


def test_emulated_position_counts_as_tracking_loss(session) -> None:
    with session.client() as c:
        session.engaged_and_moving(c)
        seen = session.frames_seen()
        r = hand(list(HOME_R + session._offset), grip=1.0, emulated=True)
        c.send_raw(frame(c.seq, session.next_t(), hand(list(HOME_L)), r))
        session.wait_frames(seen + 1)
        rec = session.tick(1)[0]
        assert rec.frames[-1].right.emulated_position and not rec.frames[-1].right.tracked
        assert not rec.engaged[1]


def test_status_haptics_and_latency_reach_the_page_and_the_log(session) -> None:
    with session.client() as c:
        session.engaged_and_moving(c)
        time.sleep(0.6)  # a ping round trip (clock offset) and some status messages
        session.drive(c, 5)
        lines = []
        session.source._next_log = 0.0
        lines += session.source.on_tick(session.records[-1])
        deadline = time.monotonic() + 5
        while not c.haptics or not c.statuses:
            assert time.monotonic() < deadline
            time.sleep(0.01)
    assert c.haptics[0]["reason"] == "engage" and c.haptics[0]["hand"] == "right"
    st = c.statuses[-1]
    assert st["connected"] and st["episode"]["state"] == "running"
    assert st["rtt_ms"] is not None and st["rtt_ms"] < 1000
    assert st["engaged"] == [False, True]
    ((level, text),) = [line for line in lines if line[1].startswith("webxr_latency ")]
    assert level == "info" and text.startswith("webxr_latency ")
    summary = json.loads(text.removeprefix("webxr_latency "))
    assert summary["frames"] >= 1
    assert summary["receipt_to_tick_end_ms"]["median"] >= 0
    assert summary["frame_to_receipt_ms"] is not None  # the client's clock is the server's
    assert abs(summary["frame_to_receipt_ms"]["median"]) < 1000


def test_an_unreachable_target_warns(session) -> None:
    warned = {"unreachable", "workspace"}
    with session.client() as c:
        session.engaged_and_moving(c)
        session.drive(c, 40, move=(0.0, 0.0, -0.6))  # 60 cm further forward: out of reach
        session.drive(c, 20)
        deadline = time.monotonic() + 5
        while not any(h.get("reason") in warned for h in c.haptics):
            assert time.monotonic() < deadline, (c.haptics, session.source.haptics_sent)
            time.sleep(0.01)
    assert {r for h, r in session.source.haptics_sent if h == "right"} & warned


# ----------------------------------------------------------------------------- issue #14, 1
def _send_at(session: Session, c: PageClient, t_ms: float, seq: int | None = None) -> None:
    """One valid-looking frame at page time ``t_ms`` (and ``seq``: default the next one)."""
    r = hand(list(HOME_R + session._offset), grip=1.0)
    c.send_raw(frame(c.seq if seq is None else seq, t_ms, hand(list(HOME_L)), r))
    if seq is None:
        c.seq += 1


def _wait_count(session: Session, key: str, n: int) -> None:
    deadline = time.monotonic() + 5
    while session.source.counts().get(key, 0) < n:
        assert time.monotonic() < deadline, session.source.counts()
        time.sleep(0.005)


@pytest.mark.parametrize("t_ms", [1e12, 2e13])
def test_a_frame_from_the_far_future_is_dropped_and_input_goes_on(session, t_ms) -> None:
    """A frame time years ahead of the receipt clock used to become the connection's and the
    loop's clock: every later frame was out of order, the arms stayed held, A was ignored."""
    with session.client() as c:
        session.engaged_and_moving(c)
        _send_at(session, c, t_ms)
        _wait_count(session, "dropped.time_range", 1)
        recs = session.drive(c, 10, move=(0.0, 0.0, -0.02))
        assert recs[-1].engaged[1] and not recs[-1].held.any(), recs[-1].reasons
        assert max(f.device_time for r in session.records for f in r.frames) < 1e6
        assert session.source.counts()["dropped.time_range"] == 1
        assert session.source.counts().get("dropped.out_of_order", 0) == 0


def test_a_huge_sequence_number_is_dropped_and_input_goes_on(session) -> None:
    with session.client() as c:
        session.engaged_and_moving(c)
        _send_at(session, c, session.next_t(), seq=2**53 - 1)
        _wait_count(session, "dropped.seq_range", 1)
        recs = session.drive(c, 10)
        assert recs[-1].engaged[1] and not recs[-1].held.any(), recs[-1].reasons
        assert max(f.seq for r in session.records for f in r.frames) < 1000
        assert session.source.counts().get("dropped.out_of_order", 0) == 0


def test_a_first_frame_from_the_far_future_is_dropped(session) -> None:
    with session.client() as c:
        _send_at(session, c, 1e12)
        _wait_count(session, "dropped.time_range", 1)
        session.engaged_and_moving(c)  # the page's real clock is accepted
        assert session.source.counts()["dropped.time_range"] == 1
