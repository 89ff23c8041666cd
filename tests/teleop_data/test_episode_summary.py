"""The episode summary record: typed values, the exact text the recorder has always written."""

from __future__ import annotations

import pytest

from teleop_data.schemas.summary import EpisodeSummary

# As record-session wrote it before the summary was typed (key order included).
SESSION_RECORD = {
    "outcome": "discard",
    "marked": "success",
    "success": "True",
    "ticks": "412",
    "duration_s": "8.240000",
    "dropped_ticks": "3",
    "dropped_session": "5",
    "events": '[[1.5, "mark_success"], [8.22, "discard"]]',
    "wall_s": "9.125",
    "recovered": "False",
    "stopped_by": "",
}
# As recover-session writes it (no wall time, a message count, recovered).
RECOVERY_RECORD = {
    "outcome": "incomplete",
    "marked": "None",
    "success": "False",
    "ticks": "17",
    "duration_s": "0.340000",
    "messages": "120",
    "dropped_ticks": "0",
    "events": '[[0.32, "recovered"]]',
    "recovered": "True",
}


@pytest.mark.parametrize("record", [SESSION_RECORD, RECOVERY_RECORD], ids=["session", "recovery"])
def test_text_round_trip_is_exact(record: dict[str, str]) -> None:
    parsed = EpisodeSummary.from_metadata(record)
    assert parsed.to_metadata() == record
    assert list(parsed.to_metadata()) == list(record)  # same key order


def test_values_are_typed() -> None:
    s = EpisodeSummary.from_metadata(SESSION_RECORD)
    assert s.outcome == "discard" and s.marked == "success"
    assert s.success is True and s.recovered is False
    assert s.ticks == 412 and s.dropped_ticks == 3 and s.dropped_session == 5
    assert s.duration_s == pytest.approx(8.24, abs=1e-12)
    assert s.wall_s == pytest.approx(9.125, abs=1e-12)
    assert s.events == ((1.5, "mark_success"), (8.22, "discard"))
    assert s.messages is None and s.stopped_by == ""
    r = EpisodeSummary.from_metadata(RECOVERY_RECORD)
    assert r.marked is None and r.success is False and r.recovered is True
    assert r.messages == 120 and r.wall_s is None and r.stopped_by is None


def test_missing_or_malformed_values_fall_back_to_defaults() -> None:
    assert EpisodeSummary.from_metadata(None) == EpisodeSummary()
    assert EpisodeSummary.from_metadata({}).outcome == "incomplete"
    s = EpisodeSummary.from_metadata({"ticks": "many", "success": "yes", "events": "{"})
    assert s.ticks == 0 and s.success is False and s.events == ()
