"""``record-session --input webxr``: a Quest 3 (or any WebXR browser) drives the arms.

An HTTPS + secure WebSocket server (:mod:`.server`) serves the page (``static/``) and receives
both controllers every XR frame; :class:`WebXRInput` (:mod:`.source`) is the teleop loop's input
source (jitter buffer, tracking loss → clutch-out, haptics and status back to the page, latency
lines for the recording); ``recorders.inputs.webxr_binding`` binds it for ``record-session``.
See docs/webxr.md.
"""

from __future__ import annotations

from recorders.webxr.config import DEFAULT_PORT, WebXRConfig
from recorders.webxr.source import LATENCY_LOG_PREFIX, WebXRInput

__all__ = ["DEFAULT_PORT", "LATENCY_LOG_PREFIX", "WebXRConfig", "WebXRInput"]
