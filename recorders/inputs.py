"""Input sources for ``record-session`` and the terminal keys for episode controls.

``scripted``: the task's scripted human-like operator (it engages, works, and presses A itself).
``webxr``: a headset (or the page's virtual controller) through WebXR: :mod:`recorders.webxr`.
Episode controls come from the input as face buttons (A save, B discard, X mark success, Y mark
fail: :data:`teleop_data.loop.EVENT_BUTTONS`); with a human input, keys in the terminal press the
same buttons (:class:`KeyButtons`), so every control takes the one path through the loop.
"""

from __future__ import annotations

import dataclasses
import os
import select
import sys
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from teleop_data.loop import InputSource
from teleop_data.operators import make_operator
from teleop_data.vr_input import EVENT_BUTTONS, LEFT_BUTTONS, ControllerFrame

INPUTS: tuple[str, ...] = ("scripted", "webxr")

TERMINAL_KEYS: dict[str, str] = {"s": "A", "d": "B", "y": "X", "n": "Y"}
"""Terminal key → controller button: s save, d discard, y mark success, n mark fail."""


@dataclass
class InputBinding:
    """An input source and how the session treats it (a human input forces real-time pacing).

    ``on_tick(record)``, if set, runs after every control tick and returns (level, text) lines
    for the recording's log; ``close()``, if set, runs once when the session ends."""

    name: str
    source: InputSource
    human: bool
    config: dict
    on_tick: Callable[[object], list[tuple[str, str]]] | None = None
    close: Callable[[], None] | None = None


def make_input(spec: str, task: str, **options) -> InputBinding:
    """The input source ``spec`` (see :data:`INPUTS`) for ``task``; ``options`` configure it
    (webxr: :class:`recorders.webxr.WebXRConfig` fields; its server starts with the first
    episode).

    Raises ValueError for an unknown name (listing the valid ones) or bad options.
    """
    if spec == "scripted":
        if options:
            raise ValueError(f"input 'scripted' takes no options, got {sorted(options)}")

        op = make_operator(task)
        return InputBinding("scripted", op, human=False, config=dataclasses.asdict(op.config))
    if spec == "webxr":
        return webxr_binding(**options)
    raise ValueError(f"unknown input {spec!r}; valid: {', '.join(INPUTS)}")


def webxr_binding(**options) -> InputBinding:
    """The ``webxr`` :class:`InputBinding`: a :class:`WebXRInput` configured
    by ``options`` (:class:`WebXRConfig` fields), a human input (wall-clock pacing), with its
    per-tick feedback and its close hook. Raises ValueError for bad options."""
    from recorders.webxr import WebXRConfig, WebXRInput  # websockets, cryptography: on demand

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


class KeyButtons:
    """Wraps an input source and adds face-button presses requested from elsewhere (terminal
    keys) to the frames it delivers. A press is held for ``hold_frames`` frames, then released,
    so the loop's edge detector sees exactly one press."""

    def __init__(self, source: InputSource, hold_frames: int = 2) -> None:
        if hold_frames < 1:
            raise ValueError(f"KeyButtons.hold_frames must be ≥ 1, got {hold_frames}")
        self.source = source
        self.hold_frames = hold_frames
        self._held: dict[str, int] = {}
        self._released: set[str] = set()

    def press(self, button: str) -> None:
        """Press ``button`` (one of EVENT_BUTTONS: A, B, X, Y) on the next frames."""
        if button not in EVENT_BUTTONS:
            raise ValueError(f"unknown episode button {button!r}; valid: {sorted(EVENT_BUTTONS)}")
        if button not in self._held:
            self._held[button] = self.hold_frames

    def reset(self, scene, rng: np.random.Generator) -> None:
        self._held.clear()
        self.source.reset(scene, rng)

    def poll(self, t: float, scene) -> list[ControllerFrame]:
        frames = self.source.poll(t, scene)
        if not self._held:
            return frames
        out = []
        for f in frames:
            left = {b for b in self._held if b in LEFT_BUTTONS}
            right = set(self._held) - left
            if left:
                f = dataclasses.replace(
                    f, left=dataclasses.replace(f.left, buttons=f.left.buttons | left)
                )
            if right:
                f = dataclasses.replace(
                    f, right=dataclasses.replace(f.right, buttons=f.right.buttons | right)
                )
            out.append(f)
            for b in list(self._held):
                self._held[b] -= 1
                if self._held[b] <= 0:
                    del self._held[b]
        return out


class TerminalKeys:
    """Single key presses from a terminal without Enter (cbreak mode), read without blocking.
    A no-op when stdin is not a TTY."""

    def __init__(self, on_key: Callable[[str], None], stream=None) -> None:
        self.on_key = on_key
        self.stream = stream or sys.stdin
        self._saved = None

    @property
    def active(self) -> bool:
        return self._saved is not None

    def __enter__(self) -> TerminalKeys:
        try:
            import termios
            import tty

            if self.stream.isatty():
                fd = self.stream.fileno()
                self._saved = termios.tcgetattr(fd)
                tty.setcbreak(fd)
        except (ImportError, OSError, ValueError):
            self._saved = None
        return self

    def poll(self) -> None:
        """Hand every key typed since the last poll to ``on_key``."""
        if self._saved is None:
            return
        fd = self.stream.fileno()
        while select.select([fd], [], [], 0)[0]:
            ch = os.read(fd, 1).decode(errors="ignore")
            if not ch:
                return
            self.on_key(ch)

    def __exit__(self, *exc) -> None:
        if self._saved is not None:
            import termios

            termios.tcsetattr(self.stream.fileno(), termios.TCSADRAIN, self._saved)
            self._saved = None
