"""The ``episode_summary`` metadata record as typed values.

MCAP metadata maps strings to strings, so the summary a recorder writes at an episode's end is
text. :class:`EpisodeSummary` is the one place that turns it into text
(:meth:`EpisodeSummary.to_metadata`) and back (:meth:`EpisodeSummary.from_metadata`); readers
never compare strings such as ``"True"`` themselves.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass

OUTCOMES = ("save", "discard", "timeout", "interrupted", "incomplete")
"""How an episode ended (``incomplete``: no summary, or recovered before its end)."""


def _flag(text: str | None) -> bool:
    return text == "True"


def _number(text: str | None, cast, default):
    if text in (None, ""):
        return default
    try:
        return cast(text)
    except (TypeError, ValueError):
        return default


def _events(text: str | None) -> tuple[tuple[float, str], ...]:
    if not text:
        return ()
    try:
        return tuple((float(t), str(e)) for t, e in json.loads(text))
    except (TypeError, ValueError):
        return ()


@dataclass(frozen=True)
class EpisodeSummary:
    """What the recorder knows at an episode's end. Optional fields (None) are not written.

    ``ticks`` control ticks recorded, ``duration_s`` s of sim time, ``dropped_ticks`` ticks the
    recorder's queue dropped in this episode (``dropped_session``: in the session so far),
    ``messages`` messages in the file (the writer adds it when absent), ``events`` (sim time s,
    name) of the operator's controls, ``wall_s`` s of wall time, ``stopped_by`` why the session
    stopped during this episode ("" when it did not)."""

    outcome: str = "incomplete"
    marked: str | None = None
    success: bool = False
    ticks: int = 0
    duration_s: float = 0.0
    dropped_ticks: int = 0
    dropped_session: int | None = None
    messages: int | None = None
    events: tuple[tuple[float, str], ...] = ()
    wall_s: float | None = None
    recovered: bool = False
    stopped_by: str | None = None

    def to_metadata(self) -> dict[str, str]:
        """The record's text form, keys in the order the recorder has always written them."""
        out = {
            "outcome": self.outcome,
            "marked": str(self.marked),
            "success": str(bool(self.success)),
            "ticks": str(int(self.ticks)),
            "duration_s": f"{self.duration_s:.6f}",
        }
        if self.messages is not None:
            out["messages"] = str(int(self.messages))
        out["dropped_ticks"] = str(int(self.dropped_ticks))
        if self.dropped_session is not None:
            out["dropped_session"] = str(int(self.dropped_session))
        out["events"] = json.dumps([[t, e] for t, e in self.events], sort_keys=True, default=str)
        if self.wall_s is not None:
            out["wall_s"] = f"{self.wall_s:.3f}"
        out["recovered"] = str(bool(self.recovered))
        if self.stopped_by is not None:
            out["stopped_by"] = self.stopped_by
        return out

    @classmethod
    def from_metadata(cls, record: Mapping[str, str] | None) -> EpisodeSummary:
        """Parse a record (missing or malformed values fall back to the defaults; an absent
        record is an ``incomplete`` episode)."""
        d = dict(record or {})
        marked = d.get("marked")
        return cls(
            outcome=d.get("outcome") or "incomplete",
            marked=None if marked in (None, "", "None") else marked,
            success=_flag(d.get("success")),
            ticks=_number(d.get("ticks"), int, 0),
            duration_s=_number(d.get("duration_s"), float, 0.0),
            dropped_ticks=_number(d.get("dropped_ticks"), int, 0),
            dropped_session=_number(d.get("dropped_session"), int, None),
            messages=_number(d.get("messages"), int, None),
            events=_events(d.get("events")),
            wall_s=_number(d.get("wall_s"), float, None),
            recovered=_flag(d.get("recovered")),
            stopped_by=d.get("stopped_by"),
        )


__all__ = ["OUTCOMES", "EpisodeSummary"]
