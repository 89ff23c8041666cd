"""Make ``docs/rerun_episode.png``: a screenshot of Rerun's web viewer showing a saved episode.

Headless, no GPU: ``rerun --web-viewer`` serves the .rrd, Debian's chromium renders the viewer
with SwiftShader (software WebGL), and the Chrome DevTools protocol (over ``websockets``) loads
the page, clicks the time ruler to put the cursor at ``--time`` and takes the screenshot.

    record-session --task pick_place --force 20 --seed 3 --episodes 1 --out /tmp/rec
    inspect-episode /tmp/rec/episode_000000.mcap --save /tmp/episode.rrd
    python docs/rerun_screenshot.py /tmp/episode.rrd docs/rerun_episode.png --time 3.5

The click position assumes the default blueprint of ``inspect-episode`` at 1600×1000 (the time
ruler spans x ≈ 204–1569 px); look at the PNG before committing it.
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

WIDTH, HEIGHT = 1600, 1000
RULER_X = (204.0, 1569.0)  # px of the time ruler's start and end in the default layout
RULER_Y = 960.0  # the streams row under the ruler


def _wait_http(url: str, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while True:
        try:
            urllib.request.urlopen(url, timeout=2).read(16)
            return
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.3)


async def _shoot(ws_url: str, page: str, out: Path, wait_s: float, click_x: float | None) -> None:
    import websockets

    async with websockets.connect(ws_url, max_size=2**28) as ws:
        ids = iter(range(1, 1_000_000))

        async def call(method: str, **params):
            i = next(ids)
            await ws.send(json.dumps({"id": i, "method": method, "params": params}))
            while True:
                msg = json.loads(await ws.recv())
                if msg.get("id") == i:
                    return msg

        await call(
            "Emulation.setDeviceMetricsOverride",
            width=WIDTH,
            height=HEIGHT,
            deviceScaleFactor=1,
            mobile=False,
        )
        await call("Page.navigate", url=page)
        await asyncio.sleep(wait_s)
        if click_x is not None:
            for kind in ("mouseMoved", "mousePressed", "mouseMoved", "mouseReleased"):
                await call(
                    "Input.dispatchMouseEvent",
                    type=kind,
                    x=click_x,
                    y=RULER_Y,
                    button="none" if kind == "mouseMoved" else "left",
                    buttons=1 if kind in ("mousePressed",) else 0,
                    clickCount=1,
                )
                await asyncio.sleep(0.3)
            await asyncio.sleep(3.0)
        shot = await call("Page.captureScreenshot", format="png")
        out.write_bytes(base64.b64decode(shot["result"]["data"]))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("rrd", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--time", type=float, default=None, help="cursor time (s); default: the end")
    p.add_argument("--duration", type=float, default=None, help="episode length (s) for --time")
    p.add_argument("--wait", type=float, default=30.0, help="s to let the viewer load")
    p.add_argument("--chromium", default=shutil.which("chromium") or "chromium")
    args = p.parse_args()
    rerun = Path(sys.executable).parent / "rerun"
    grpc, web, cdp = 9886, 9096, 9336
    server = subprocess.Popen(
        [str(rerun), "--web-viewer", "--port", str(grpc), "--web-viewer-port", str(web),
         str(args.rrd)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # `rerun` is a wrapper around the viewer binary: stop both
    )  # fmt: skip
    profile = tempfile.mkdtemp(prefix="chromium-")
    browser = None
    try:
        _wait_http(f"http://127.0.0.1:{web}/", 30)
        browser = subprocess.Popen(
            [args.chromium, "--headless=new", "--no-sandbox", "--use-angle=swiftshader",
             "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist", "--no-first-run",
             "--disable-background-networking", f"--remote-debugging-port={cdp}",
             f"--window-size={WIDTH},{HEIGHT}", f"--user-data-dir={profile}", "about:blank"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )  # fmt: skip
        _wait_http(f"http://127.0.0.1:{cdp}/json/version", 30)
        targets = json.load(urllib.request.urlopen(f"http://127.0.0.1:{cdp}/json/list"))
        ws_url = next(t["webSocketDebuggerUrl"] for t in targets if t["type"] == "page")
        page = f"http://127.0.0.1:{web}/?url=rerun%2Bhttp%3A%2F%2Flocalhost%3A{grpc}%2Fproxy"
        click = None
        if args.time is not None:
            if not args.duration:
                p.error("--time needs --duration (the episode's length in s)")
            x0, x1 = RULER_X
            click = x0 + (x1 - x0) * min(max(args.time / args.duration, 0.0), 1.0)
        asyncio.run(_shoot(ws_url, page, args.out, args.wait, click))
        print(f"wrote {args.out}")
    finally:
        for proc in (browser, server):
            if proc is not None:
                try:
                    os.killpg(proc.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
                proc.wait(10)
        shutil.rmtree(profile, ignore_errors=True)


if __name__ == "__main__":
    main()
