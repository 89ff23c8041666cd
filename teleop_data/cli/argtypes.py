"""What the command-line tools share: argparse value types (one-line errors that name the
value) and the one-line ``PROG: error: …`` exit."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable


def fail(prog: str, message: object, code: int) -> int:
    """Print ``PROG: error: MESSAGE`` (whitespace folded into one line) to stderr; returns
    ``code``, the exit status."""
    print(f"{prog}: error: {' '.join(str(message).split())}", file=sys.stderr)
    return code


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


def port(text: str) -> int:
    """A TCP port, 0..65535 (0: any free one)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid port: {text!r}") from None
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"a port is 0..65535, got {v}")
    return v
