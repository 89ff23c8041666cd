"""LeRobot's video-decoder probe: one short line instead of a dozen tracebacks (the plugin's
filter, installed on import)."""

from __future__ import annotations

import logging

import pytest
from lerobot_policy_teleop_lstm import video_probe


def _probe_text() -> str:
    """A warning shaped like LeRobot 0.6.1's on a machine without FFmpeg libraries."""
    tb = "Traceback (most recent call last):\n  File ...\nOSError: libavutil.so.59: not found\n"
    return (
        "Could not load libtorchcodec. Likely causes: ...\n"
        + "".join(f"FFmpeg version {v}:\n{tb}" for v in (8, 7, 6, 5, 4))
        + f"\n{video_probe.MARKER} (see the error above). Falling back to 'pyav' as a default "
        "decoder."
    )


def test_the_probe_warning_becomes_one_line_once(caplog: pytest.LogCaptureFixture) -> None:
    f = video_probe.quiet()
    assert video_probe.quiet() is f  # installed once, by the plugin's import already
    assert logging.getLogger(video_probe.LOGGER).filters.count(f) == 1
    f.seen = 0
    logger = logging.getLogger(video_probe.LOGGER)
    with caplog.at_level(logging.INFO, logger=video_probe.LOGGER):
        logger.warning("%s", _probe_text())
        logger.info("Imported third-party plugin: %s", "x")
        logger.warning(_probe_text())
    got = [(r.levelno, r.getMessage()) for r in caplog.records if r.name == video_probe.LOGGER]
    assert got == [
        (logging.WARNING, video_probe.SHORT),
        (logging.INFO, "Imported third-party plugin: x"),
    ]
    assert "\n" not in video_probe.SHORT


def test_lerobots_real_probe_logs_no_traceback(caplog: pytest.LogCaptureFixture) -> None:
    """On this machine the probe fails or succeeds; either way nothing multi-line is logged."""
    from lerobot.utils.import_utils import get_safe_default_video_backend

    with caplog.at_level(logging.INFO):
        for _ in range(2):
            assert get_safe_default_video_backend() in ("torchcodec", "pyav")
    text = "\n".join(r.getMessage() for r in caplog.records)
    assert "Traceback" not in text and "libtorchcodec" not in text, text[:2000]
