"""The WebXR input's parts on their own: message validation, the jitter buffer, the settings,
the certificate, and the HTTPS side of the server (no teleop loop, no browser)."""

from __future__ import annotations

import http.client
import json
import logging
import math
import socket
import ssl
import time

import numpy as np
import pytest

from recorders.webxr import WebXRConfig, WebXRInput
from recorders.webxr.certs import (
    CertificateError,
    certificate_names,
    ensure_certificate,
    server_context,
)
from recorders.webxr.client import PageClient, frame, hand
from recorders.webxr.jitter import JitterBuffer
from recorders.webxr.protocol import (
    DROP_REASONS,
    FrameMessage,
    HelloMessage,
    Malformed,
    PingMessage,
    PongMessage,
    parse_message,
)
from teleop_data.vr_input import to_robot_frame


# ----------------------------------------------------------------------------- protocol
def _frame(**over) -> dict:
    f = json.loads(frame(3, 1234.5, hand((-0.2, 1.0, -0.3)), hand((0.2, 1.0, -0.3), grip=0.7)))
    f.update(over)
    return f


def test_a_frame_is_parsed_and_its_quaternion_turned_wxyz() -> None:
    q_xyzw = [0.0, math.sin(0.25), 0.0, math.cos(0.25)]  # 0.5 rad about WebXR y (up)
    f = _frame()
    f["right"]["q"] = q_xyzw
    f["right"]["buttons"] = ["A", "thumbstick"]
    f["left"]["buttons"] = ["Y"]
    msg = parse_message(json.dumps(f))
    assert isinstance(msg, FrameMessage) and msg.seq == 3 and msg.t_ms == 1234.5
    np.testing.assert_allclose(msg.right.orientation, [q_xyzw[3], *q_xyzw[:3]])
    np.testing.assert_array_equal(msg.right.position, [0.2, 1.0, -0.3])  # stays WebXR
    assert msg.right.grip == 0.7 and msg.right.buttons == {"A", "thumbstick"}
    assert msg.left.buttons == {"Y"} and msg.right.tracked
    # the clutch's own conversion: WebXR up is robot z, WebXR -z is robot x (forward)
    p, q = to_robot_frame(msg.right)
    np.testing.assert_allclose(p, [0.3, -0.2, 1.0])
    np.testing.assert_allclose(q, [math.cos(0.25), 0.0, 0.0, math.sin(0.25)], atol=1e-12)


def test_an_untracked_hand_may_have_no_pose() -> None:
    f = _frame()
    f["left"] = hand(None, None, tracked=False)
    msg = parse_message(json.dumps(f))
    assert not msg.left.tracked and np.isnan(msg.left.position).all()


def test_emulated_position_is_untracked_unless_configured() -> None:
    f = _frame()
    f["right"]["emulated"] = True
    assert not parse_message(json.dumps(f)).right.tracked
    kept = parse_message(json.dumps(f), emulated_is_lost=False).right
    assert kept.tracked and kept.emulated_position


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("{", "bad_json"),
        ("[1, 2]", "schema"),
        ('"frame"', "schema"),
        ('{"type": "frame"}', "schema"),
        ('{"type": "warp", "x": 1}', "unknown_type"),
        ('{"type": "ping", "id": 1, "c": NaN}', "nonfinite"),
        ('{"type": "ping", "id": 1, "c": 1e999}', "nonfinite"),
        ('{"type": "ping", "id": true, "c": 1}', "schema"),
        ('{"type": "ping", "id": -1, "c": 1}', "schema"),
        ('{"type": "ping", "id": 1, "c": 1, "extra": 0}', "schema"),
        ('{"type": "pong", "id": 1, "s": "a", "c": 1}', "schema"),
        ('{"type": "hello", "mode": 3, "agent": ""}', "schema"),
    ],
)
def test_bad_messages_raise_malformed_with_a_counted_reason(text, reason) -> None:
    with pytest.raises(Malformed) as e:
        parse_message(text)
    assert e.value.reason == reason and reason in DROP_REASONS


def _bad_frame(path: tuple, value) -> str:
    f = _frame()
    d = f
    for k in path[:-1]:
        d = d[k]
    d[path[-1]] = value
    return json.dumps(f)


@pytest.mark.parametrize(
    ("path", "value", "reason"),
    [
        (("seq",), 1.5, "schema"),
        (("seq",), "1", "schema"),
        (("t",), -1, "schema"),
        (("t",), None, "schema"),
        (("right",), None, "schema"),
        (("right", "p"), [0, 1], "schema"),
        (("right", "p"), [0, 1, "2"], "schema"),
        (("right", "p"), [0, 1, 1e6], "schema"),
        (("right", "p"), None, "schema"),  # tracked without a pose
        (("right", "q"), [0, 0, 0, 0], "bad_quaternion"),
        (("right", "q"), [0, 0, 0, 2], "bad_quaternion"),
        (("right", "grip"), 1.5, "schema"),
        (("right", "grip"), True, "schema"),
        (("right", "trigger"), -0.1, "schema"),
        (("right", "buttons"), ["X"], "schema"),  # X is a left button
        (("right", "buttons"), "A", "schema"),
        (("left", "buttons"), ["menu"], "schema"),
        (("right", "tracked"), 1, "schema"),
        (("right", "extra"), 0, "schema"),
        (("extra",), 0, "schema"),
    ],
)
def test_bad_frames_are_rejected(path, value, reason) -> None:
    with pytest.raises(Malformed) as e:
        parse_message(_bad_frame(path, value))
    assert e.value.reason == reason


def test_nan_literals_in_a_pose_are_nonfinite() -> None:
    text = json.dumps(_frame()).replace('"p": [0.2', '"p": [NaN', 1)
    with pytest.raises(Malformed) as e:
        parse_message(text)
    assert e.value.reason == "nonfinite"


def test_other_messages() -> None:
    assert parse_message('{"type":"ping","id":2,"c":5.5}') == PingMessage(2, 5.5)
    assert parse_message('{"type":"pong","id":2,"s":1,"c":5}') == PongMessage(2, 1.0, 5.0)
    h = parse_message(json.dumps({"type": "hello", "mode": "virtual", "agent": "x" * 999}))
    assert h == HelloMessage("virtual", "x" * 256)
    with pytest.raises(Malformed) as e:
        parse_message(b"\x00")
    assert e.value.reason == "binary"


# ----------------------------------------------------------------------------- jitter buffer
def test_jitter_buffer_without_delay_releases_on_receipt() -> None:
    b = JitterBuffer(0.0, 8)
    assert b.push("a", receipt=10.0, device_time=1.0) == 10.0
    assert b.pop_ready(9.99) == [] and [x.item for x in b.pop_ready(10.0)] == ["a"]


def test_jitter_buffer_smooths_network_jitter() -> None:
    """Frames made every 10 ms arrive with 0–8 ms of jitter; with a 10 ms playout delay they
    leave exactly 10 ms apart, each at (fastest transit + delay) after it was made."""
    b = JitterBuffer(0.010, 64)
    rng = np.random.default_rng(0)
    made = np.arange(20) * 0.010
    jitter = rng.uniform(0.0, 0.008, 20)
    jitter[0] = 0.0  # the fastest transit is seen first
    releases = [
        b.push(i, 100.0 + d + j, d) for i, (d, j) in enumerate(zip(made, jitter, strict=True))
    ]
    np.testing.assert_allclose(np.diff(releases), 0.010, atol=1e-9)
    assert releases[0] == pytest.approx(100.010)
    assert [x.item for x in b.pop_ready(100.0 + 0.19 + 0.0101)] == list(range(20))


def test_jitter_buffer_releases_late_frames_at_once_and_keeps_order() -> None:
    b = JitterBuffer(0.005, 8)
    b.push("fast", receipt=1.000, device_time=0.0)
    b.push("late", receipt=1.100, device_time=0.010)  # 90 ms late: no extra wait
    assert [x.item for x in b.pop_ready(1.005)] == ["fast"]
    assert [(x.item, x.release) for x in b.pop_ready(1.100)] == [("late", 1.100)]


def test_jitter_buffer_forgets_an_old_fast_transit_and_a_new_clock() -> None:
    b = JitterBuffer(0.01, 8, window_s=1.0)
    b.push(0, receipt=1.0, device_time=0.9)  # transit 0.1
    assert [x.release for x in b.pop_ready(2.0)] == [pytest.approx(1.01)]
    b.push(1, receipt=3.0, device_time=2.7)  # transit 0.3; the 0.1 one is out of the window
    assert b.pop_ready(3.0099) == [] and len(b.pop_ready(3.01)) == 1
    b.new_clock()
    assert b.push(2, receipt=4.0, device_time=50.0) == pytest.approx(4.01)


def test_jitter_buffer_drops_the_oldest_when_full() -> None:
    b = JitterBuffer(0.0, 3)
    for i in range(5):
        b.push(i, receipt=float(i), device_time=float(i))
    assert b.overflowed == 2 and [x.item for x in b.pop_ready(10.0)] == [2, 3, 4]
    assert b.clear() == 0


def test_jitter_buffer_checks_its_arguments() -> None:
    with pytest.raises(ValueError, match="delay_s"):
        JitterBuffer(-0.1, 3)
    with pytest.raises(ValueError, match="capacity"):
        JitterBuffer(0.0, 0)


# ----------------------------------------------------------------------------- config
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"port": 70000}, "WebXRConfig.port"),
        ({"port": True}, "WebXRConfig.port"),
        ({"host": ""}, "WebXRConfig.host"),
        ({"cert": "a.pem"}, "WebXRConfig.cert and WebXRConfig.key go together"),
        ({"token": "short"}, "WebXRConfig.token"),
        ({"token": "x" * 15 + "/"}, "WebXRConfig.token"),
        ({"max_message_bytes": 10}, "WebXRConfig.max_message_bytes"),
        ({"max_rate_hz": 0}, "WebXRConfig.max_rate_hz"),
        ({"jitter_delay_s": -1}, "WebXRConfig.jitter_delay_s"),
        ({"jitter_delay_s": 2.0}, "WebXRConfig.jitter_delay_s must be ≤ 0.5"),
        ({"lost_after_s": float("nan")}, "WebXRConfig.lost_after_s"),
        ({"start_timeout_s": 0}, "WebXRConfig.start_timeout_s"),
        ({"wait_for_start": 1}, "WebXRConfig.wait_for_start"),
    ],
)
def test_config_names_the_bad_field(kwargs, match) -> None:
    with pytest.raises(ValueError, match=match):
        WebXRConfig(**kwargs)


def test_config_token_is_required_off_loopback() -> None:
    assert not WebXRConfig().token_required
    assert not WebXRConfig(host="localhost").token_required
    assert WebXRConfig(host="0.0.0.0").token_required
    assert WebXRConfig(host="192.168.1.20").token_required
    assert WebXRConfig(require_token=True).token_required
    assert not WebXRConfig(host="0.0.0.0", require_token=False).token_required


# ----------------------------------------------------------------------------- certificates
def test_a_self_signed_certificate_is_made_once_and_reused(tmp_path) -> None:
    from cryptography import x509

    a = ensure_certificate("127.0.0.1", cert_dir=tmp_path)
    assert a.created and a.self_signed and a.cert.parent == tmp_path
    assert (a.key.stat().st_mode & 0o777) == 0o600
    cert = x509.load_pem_x509_certificate(a.cert.read_bytes())
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "localhost" in san.get_values_for_type(x509.DNSName)
    assert {str(i) for i in san.get_values_for_type(x509.IPAddress)} >= {"127.0.0.1", "::1"}
    b = ensure_certificate("localhost", cert_dir=tmp_path)
    assert not b.created and b.fingerprint == a.fingerprint
    server_context(b)  # the pair loads
    # a host it does not name yet makes a new one
    c = ensure_certificate("teleop-box.example", cert_dir=tmp_path)
    assert c.created and c.fingerprint != a.fingerprint and "teleop-box.example" in c.names


def test_lan_names_include_the_lan_addresses() -> None:
    dns, ips = certificate_names("0.0.0.0", lan=True)
    assert "localhost" in dns and "127.0.0.1" in ips and "0.0.0.0" not in ips


def test_the_users_own_certificate(tmp_path) -> None:
    mine = ensure_certificate("localhost", cert_dir=tmp_path / "mine")
    info = ensure_certificate("localhost", cert=mine.cert, key=mine.key, cert_dir=tmp_path / "x")
    assert not info.created and info.cert == mine.cert and not (tmp_path / "x").exists()
    with pytest.raises(CertificateError, match="--key: no key file"):
        ensure_certificate("localhost", cert=mine.cert, key=tmp_path / "nope.pem")
    bad = tmp_path / "bad.pem"
    bad.write_text("not a certificate")
    with pytest.raises(CertificateError, match="--cert: .* is not a PEM certificate"):
        ensure_certificate("localhost", cert=bad, key=mine.key)


# ----------------------------------------------------------------------------- HTTPS
@pytest.fixture
def served(tmp_path):
    src = WebXRInput(
        WebXRConfig(port=0, cert_dir=tmp_path, wait_for_start=False), message=lambda s: None
    )
    src.start()
    yield src
    src.close()


def _get(src: WebXRInput, path: str, host: str | None = None):
    ctx = ssl.create_default_context(cafile=str(src.certificate.cert))
    conn = http.client.HTTPSConnection("localhost", src.server.port, context=ctx, timeout=5)
    headers = {"Host": host} if host else {}
    conn.request("GET", path, headers=headers)
    r = conn.getresponse()
    body = r.read()
    conn.close()
    return r, body


def test_the_page_and_its_assets_are_served_with_strict_headers(served) -> None:
    r, body = _get(served, "/")
    assert r.status == 200 and r.getheader("Content-Type").startswith("text/html")
    assert b'src="app.js"' in body
    assert "default-src 'self'" in r.getheader("Content-Security-Policy")
    assert r.getheader("Referrer-Policy") == "no-referrer"
    assert r.getheader("Cache-Control") == "no-store"
    r, body = _get(served, "/app.js")
    assert r.status == 200 and r.getheader("Content-Type").startswith("text/javascript")
    assert b"requestSession" in body and b"hapticActuators" in body
    assert _get(served, "/style.css")[0].status == 200
    assert _get(served, "/favicon.ico")[0].status == 204
    assert _get(served, "/../pyproject.toml")[0].status == 404
    assert _get(served, "/source.py")[0].status == 404


def test_a_foreign_host_header_is_refused(served) -> None:
    """DNS rebinding: a page on another name that resolves here must not reach the server."""
    r, _ = _get(served, "/", host=f"attacker.example:{served.server.port}")
    assert r.status == 403
    assert served.counts()["rejected_host"] == 1


def _raw_request(src: WebXRInput, head: str) -> bytes:
    """Send ``head`` (request line and headers, CRLF-separated) over TLS; the raw answer."""
    ctx = ssl.create_default_context(cafile=str(src.certificate.cert))
    with socket.create_connection(("localhost", src.server.port), timeout=5) as raw:
        with ctx.wrap_socket(raw, server_hostname="localhost") as s:
            s.sendall(head.encode() + b"\r\n\r\n")
            out = b""
            while chunk := s.recv(65536):
                out += chunk
    return out


def test_two_host_headers_are_a_bad_request_without_a_traceback(served, caplog) -> None:
    """Issue #14, 8: duplicate Host headers made websockets raise (HTTP 500, a traceback)."""
    port = served.server.port
    with caplog.at_level(logging.DEBUG):
        answer = _raw_request(
            served, f"GET / HTTP/1.1\r\nHost: localhost:{port}\r\nHost: evil.example"
        )
    assert answer.startswith(b"HTTP/1.1 400 "), answer[:80]
    assert b"Host" in answer
    assert not [r for r in caplog.records if r.exc_info], [r.getMessage() for r in caplog.records]
    assert served.counts()["rejected_host"] == 1
    assert _get(served, "/")[0].status == 200  # the server goes on


def test_the_token_url_redirects_to_its_folder(tmp_path) -> None:
    src = WebXRInput(
        WebXRConfig(port=0, cert_dir=tmp_path, require_token=True), message=lambda s: None
    )
    src.start()
    try:
        token = src.server.token
        assert len(token) >= 24
        r, _ = _get(src, f"/{token}")
        assert r.status == 308 and r.getheader("Location") == f"/{token}/"
        assert _get(src, f"/{token}/app.js")[0].status == 200
    finally:
        src.close()


def test_a_port_in_use_says_how_to_fix_it(served, tmp_path) -> None:
    other = WebXRInput(
        WebXRConfig(port=served.server.port, cert_dir=tmp_path), message=lambda s: None
    )
    with pytest.raises(OSError, match="pass another --port"):
        other.start()


def test_the_start_press_is_waited_for(served) -> None:
    """reset() waits for A (a rising edge) and drops the frames that came before it."""
    import threading

    cfg = WebXRConfig(port=0, cert_dir=served.config.cert_dir, start_timeout_s=10.0)
    src = WebXRInput(cfg, message=lambda s: None)
    src.start()
    try:
        with PageClient(src.urls[-1], src.certificate.cert) as c:
            done = threading.Event()
            th = threading.Thread(target=lambda: (src.reset(None, None), done.set()))
            th.start()
            for _ in range(5):
                c.send_frame(hand(), hand(buttons=()))
                time.sleep(0.02)
            assert not done.is_set()
            c.send_frame(hand(), hand(buttons=["A"]))
            assert done.wait(5.0)
            th.join()
            assert src.episode.state == "running" and len(src.buffer) == 0
    finally:
        src.close()


def test_nobody_pressing_start_times_out(tmp_path) -> None:
    cfg = WebXRConfig(port=0, cert_dir=tmp_path, start_timeout_s=0.2)
    with WebXRInput(cfg, message=lambda s: None) as src:
        with pytest.raises(TimeoutError, match="press A"):
            src.reset(None, None)
