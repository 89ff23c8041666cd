"""``record-session --input webxr``: a Quest 3 (or any WebXR browser) drives the arms.

An HTTPS + secure WebSocket server (:mod:`.server`) serves the page (``static/``) and receives
both controllers every XR frame; :class:`WebXRInput` (:mod:`.source`) is the teleop loop's input
source (jitter buffer, tracking loss → clutch-out, haptics and status back to the page, latency
lines for the recording). See docs/webxr.md.
"""

from __future__ import annotations

from recorders.webxr.config import DEFAULT_PORT, WebXRConfig
from recorders.webxr.source import LATENCY_LOG_PREFIX, WebXRInput


def make_binding(**options):
    """The ``webxr`` :class:`recorders.inputs.InputBinding`: a :class:`WebXRInput` configured
    by ``options`` (:class:`WebXRConfig` fields), a human input (wall-clock pacing), with its
    per-tick feedback and its close hook. Raises ValueError for bad options."""
    from recorders.inputs import InputBinding

    try:
        config = WebXRConfig(**options)
    except TypeError as e:  # an unknown keyword
        raise ValueError(f"webxr: {e}".replace("WebXRConfig.__init__()", "WebXRConfig")) from None
    source = WebXRInput(config)
    return InputBinding(
        "webxr",
        source,
        human=True,
        config=source.describe(),
        on_tick=source.on_tick,
        close=source.close,
    )


__all__ = ["DEFAULT_PORT", "LATENCY_LOG_PREFIX", "WebXRConfig", "WebXRInput", "make_binding"]
