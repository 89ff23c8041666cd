"""One line instead of LeRobot's video-decoder tracebacks on a machine without FFmpeg libraries.

Every ``LeRobotDataset`` LeRobot 0.6.1 opens asks ``get_safe_default_video_backend()`` whether
``torchcodec`` loads; where the FFmpeg shared libraries are missing it logs one warning holding
a traceback per FFmpeg version tried (a dozen in all, twice per ``lerobot-train`` run) and falls
back to ``pyav``. This policy's datasets hold no video, so the fallback is harmless: the filter
installed by :func:`quiet` replaces that warning with one short line, once per process, and
passes every other record through unchanged. Installed when the plugin is imported (which
``lerobot-train`` does before it opens the dataset).
"""

from __future__ import annotations

import logging

LOGGER = "lerobot.utils.import_utils"
"""The LeRobot logger that reports the probe."""
MARKER = "'torchcodec' is installed but cannot be loaded"
SHORT = (
    "torchcodec cannot load the FFmpeg libraries (none installed?): LeRobot decodes video with "
    "pyav instead; teleop_lstm datasets hold no video, so this is harmless"
)


class VideoProbeFilter(logging.Filter):
    """Rewrites the torchcodec-probe warning to :data:`SHORT` the first time, drops repeats."""

    def __init__(self) -> None:
        super().__init__()
        self.seen = 0

    def filter(self, record: logging.LogRecord) -> bool:
        try:
            text = record.getMessage()
        except Exception:  # a malformed record is not ours to judge
            return True
        if MARKER not in text:
            return True
        self.seen += 1
        record.msg, record.args, record.exc_info, record.exc_text = SHORT, (), None, None
        return self.seen == 1


def quiet() -> VideoProbeFilter:
    """Install the filter on LeRobot's logger (once; returns the installed filter)."""
    logger = logging.getLogger(LOGGER)
    for f in logger.filters:
        if isinstance(f, VideoProbeFilter):
            return f
    f = VideoProbeFilter()
    logger.addFilter(f)
    return f
