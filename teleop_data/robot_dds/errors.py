"""The DDS link's error, importable without CycloneDDS (callers catch it cheaply)."""

from __future__ import annotations


class RobotLinkError(RuntimeError):
    """The robot could not be reached or refused to start; the message says what to check."""
