"""WebXR input: server-side latency from the receipt of a controller frame to the motor command
that used it, with a local client at 90 Hz.

The real pieces run as in ``record-session --input webxr``: the HTTPS/WSS server thread, the
jitter buffer, the teleop loop (clutch, safety, IK+PD, physics) paced to the wall clock at
50 Hz. A client thread on the same machine sends frames over TLS at 90 Hz with the right grip
engaged and the controller moving. For each control tick, the newest frame it consumed is the
one whose pose drove the command; its latency is the time from its receipt (server thread,
after the WebSocket read) to the moment the loop hands the safe command to the PD
(``controller.sync``, right before the physics step). The parts: held in the jitter buffer
(receipt → release), waiting for the next control tick (release → poll), and the tick's own
work (poll → command).

    python benchmarks/bench_webxr.py --seconds 20
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.common import machine, write_section  # noqa: E402
from recorders.webxr.client import PageClient, hand
from teleop_data.robot import CONTROL_DT
from teleop_data.sim import TeleopSim


class TimedController:
    """Wraps a controller and notes when each tick's command goes to the PD."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.name = inner.name
        self.t_command: float | None = None

    def reset(self, q) -> None:
        self.inner.reset(q)

    def act(self, obs, active):
        return self.inner.act(obs, active)

    def sync(self, q_command) -> None:
        self.t_command = time.monotonic()
        self.inner.sync(q_command)


def client_thread(url: str, cafile: Path, rate_hz: float, stop: threading.Event) -> None:
    period = 1.0 / rate_hz
    with PageClient(url, cafile) as c:
        t0 = time.monotonic()
        k = 0
        while not stop.is_set():
            t = time.monotonic() - t0
            # Grip released for 0.3 s, then engaged; a slow 4 cm circle in the frontal plane.
            grip = 1.0 if t > 0.3 else 0.0
            p = (0.2 + 0.04 * math.cos(0.5 * t), 1.1 + 0.04 * math.sin(0.5 * t), -0.35)
            c.send_frame(hand((-0.2, 1.1, -0.35)), hand(p, grip=grip))
            k += 1
            delay = t0 + k * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)


def run(seconds: float, jitter_delay_s: float, rate_hz: float) -> dict:
    from recorders.webxr import WebXRConfig, WebXRInput
    from teleop_data.controllers import make_controller
    from teleop_data.loop import TeleopLoop

    logging.getLogger("teleop_data.safety").setLevel(logging.ERROR)
    with tempfile.TemporaryDirectory() as tmp:
        cfg = WebXRConfig(
            port=0, cert_dir=Path(tmp), wait_for_start=False, jitter_delay_s=jitter_delay_s
        )
        src = WebXRInput(cfg, message=lambda s: None)
        src.start()
        released: dict[int, tuple[float, float, float]] = {}  # seq → (receipt, release, poll)
        pop = src.buffer.pop_ready

        def timed_pop(now: float):
            out = pop(now)
            for b in out:
                released[b.item.seq] = (b.receipt, b.release, now)
            return out

        src.buffer.pop_ready = timed_pop
        sim = TeleopSim("pick_place")
        ctrl = TimedController(make_controller("ik"))
        loop = TeleopLoop(sim, ctrl, src)
        loop.reset(0)
        stop = threading.Event()
        th = threading.Thread(
            target=client_thread, args=(src.urls[-1], src.certificate.cert, rate_hz, stop)
        )
        th.start()
        total, held, wait, work, transit = [], [], [], [], []
        engaged_ticks = 0
        ticks = int(round(seconds / CONTROL_DT))
        wall0 = time.monotonic() + 0.5  # let the client connect
        time.sleep(0.5)
        for k in range(ticks):
            rec = loop.tick()
            src.on_tick(rec)
            if rec.frames and k > 25:
                seq = rec.frames[-1].seq
                if seq in released:
                    receipt, release, poll = released[seq]
                    total.append(ctrl.t_command - receipt)
                    held.append(release - receipt)
                    wait.append(poll - release)
                    work.append(ctrl.t_command - poll)
                lat = src._receipts.get(seq)
                if lat is not None and lat[1] is not None:
                    transit.append(lat[1] / 1000.0)
            engaged_ticks += bool(rec.engaged[1])
            delay = wall0 + (k + 1) * CONTROL_DT - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        stop.set()
        th.join()
        counts = src.counts()
        src.close()

    def ms(a) -> dict[str, float]:
        a = np.asarray(a) * 1000.0
        return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99))}

    return {
        "jitter_delay_ms": jitter_delay_s * 1000.0,
        "ticks": ticks,
        "measured": len(total),
        "engaged_ticks": engaged_ticks,
        "total": ms(total),
        "held": ms(held),
        "wait": ms(wait),
        "work": ms(work),
        "transit": ms(transit) if transit else None,
        "frames": counts.get("frames", 0),
        "dropped": sum(v for k, v in counts.items() if k.startswith("dropped.")),
        "counts": counts,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="per configuration (default 20)")
    ap.add_argument("--rate", type=float, default=90.0, help="client frame rate, Hz (default 90)")
    ap.add_argument("--no-write", action="store_true", help="print only")
    args = ap.parse_args()
    load0 = os.getloadavg()[0]
    rows = [run(args.seconds, d, args.rate) for d in (0.010, 0.0)]
    load1 = os.getloadavg()[0]
    lines = [
        "## WebXR input: receipt of a controller frame → motor command",
        "",
        f"Machine: {machine()}; client, server thread, loop and physics share the machine, "
        f"unpinned; 1-minute load average {load0:.2f} before, {load1:.2f} after (other jobs on "
        "the machine show here). Command: "
        f"`python benchmarks/bench_webxr.py --seconds {args.seconds:g}`.",
        "",
        f"A local client sends frames over TLS WebSocket at {args.rate:g} Hz (right grip engaged, "
        "controller moving); the loop runs IK+PD on pick_place paced to the wall clock at 50 Hz, "
        "as `record-session --input webxr` does. Latency of the newest frame of each tick, from "
        "its receipt on the server thread to the safe command handed to the PD "
        "(`controller.sync`, just before the physics step), split into time held in the jitter "
        "buffer, time waiting for the next 50 Hz tick, and the tick's own work. Transit is the "
        "client's send time → receipt (same clock: TLS, WebSocket framing, JSON validation).",
        "",
        "| jitter delay ms | receipt→command median ms | p99 ms | buffer median | wait for tick "
        "median | tick work median (p99) | transit median (p99) | frames | dropped | ticks "
        "measured |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        tr = r["transit"]
        lines.append(
            f"| {r['jitter_delay_ms']:.0f} | {r['total']['median']:.1f} | {r['total']['p99']:.1f} "
            f"| {r['held']['median']:.1f} | {r['wait']['median']:.1f} | "
            f"{r['work']['median']:.2f} ({r['work']['p99']:.2f}) | "
            + (f"{tr['median']:.2f} ({tr['p99']:.2f})" if tr else "–")
            + f" | {r['frames']} | {r['dropped']} | {r['measured']} |"
        )
    drops = {k: v for r in rows for k, v in r["counts"].items() if k.startswith("dropped.")}
    if drops:
        lines += ["", f"Drops by reason (both runs): {drops}."]
    lines += [
        "",
        "Reading: the loop uses the newest frame of each tick, which had arrived on average half "
        f"a frame period ({500.0 / args.rate:.1f} ms at {args.rate:g} Hz) before the tick, so "
        "the median is about that plus the playout delay plus the tick's own work before the "
        "command (clutch, input safety, mink IK, output safety; the PD and the physics run "
        "after it); the tail is the "
        "2-core machine's scheduling (client, server thread and loop share it). "
        "The default 10 ms playout delay smooths network jitter up to 10 ms (a Wi-Fi link to a "
        "headset has more than localhost); `jitter_delay_s=0` delivers frames on receipt.",
    ]
    body = "\n".join(lines)
    print(body)
    if not args.no_write:
        write_section("webxr", body)


if __name__ == "__main__":
    main()
