"""argparse value types shared by the command-line tools: one-line errors that name the value."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid integer: {text!r}") from None


def positive_int(text: str) -> int:
    """An integer ≥ 1."""
    v = _int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be ≥ 1, got {v}")
    return v


def nonneg_int(text: str) -> int:
    """An integer ≥ 0."""
    v = _int(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be ≥ 0, got {v}")
    return v


def nonneg_float(what: str) -> Callable[[str], float]:
    """A parser for a finite number ≥ 0; ``what`` names it in errors (e.g. "force in N")."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"invalid {what}: {text!r}") from None
        if not math.isfinite(v) or v < 0:
            raise argparse.ArgumentTypeError(f"{what} must be finite and ≥ 0, got {text!r}")
        return v

    return parse


def positive_float(what: str) -> Callable[[str], float]:
    """A parser for a finite number > 0; ``what`` names it in errors."""
    nonneg = nonneg_float(what)

    def parse(text: str) -> float:
        v = nonneg(text)
        if v <= 0:
            raise argparse.ArgumentTypeError(f"{what} must be > 0, got {text!r}")
        return v

    return parse
