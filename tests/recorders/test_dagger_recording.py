"""DAgger labels end to end: ``record-session --expert SPEC --beta B`` records the expert's
command every tick, the label equals the expert's command on the state re-simulated from the
file, ``convert-sessions --action-source expert`` writes it as ``action``, and a file recorded
before the labels existed still converts (and is refused for expert actions)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from conversions.cli import convert_main
from conversions.frames import ResampleConfig, build_pieces
from conversions.recording import read_episode
from recorders.cli import record_main
from recorders.reading import iter_messages
from recorders.replay import replay_expert_labels
from teleop_data import schemas

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"
V1_FILE = FIXTURES / "recording_v1" / "episode_000000.mcap"
EXPERT = "ik_gravity"


@pytest.fixture(scope="module")
def dagger(tmp_path_factory) -> Path:
    """Two pick_place episodes driven by ``ik`` or (β = 0.5, per episode) by the expert
    ``ik_gravity``, with labels: seed 0 draws the expert, seed 1 the controller."""
    out = tmp_path_factory.mktemp("dagger") / "rec"
    argv = ["--episodes", "2", "--seed", "0", "--out", str(out), "--status-interval", "30"]
    rc = record_main([*argv, "--controller", "ik", "--expert", EXPERT, "--beta", "0.5"])
    assert rc == 0
    return out


def _files(folder: Path) -> list[Path]:
    return sorted(folder.glob("episode_*.mcap"))


def test_the_metadata_names_the_expert_and_who_drove(dagger) -> None:
    infos = [read_episode(f, controller=False, logs=False).info for f in _files(dagger)]
    assert [i.episode["driver"] for i in infos] == ["expert", "controller"]
    assert all(i.episode["expert"] == EXPERT and i.episode["beta"] == "0.5" for i in infos)
    assert all(i.session["recording_format"] == schemas.RECORDING_FORMAT for i in infos)


def test_the_label_is_the_experts_command_on_the_resimulated_state(dagger) -> None:
    for f in _files(dagger):
        ticks = read_episode(f, controller=False, logs=False).ticks
        q, tau, state_dev = replay_expert_labels(f, EXPERT)
        assert state_dev <= 1e-12  # the re-simulation is the recording's trajectory
        assert q.shape == ticks.expert_q_command.shape == (len(ticks), 14)
        np.testing.assert_allclose(ticks.expert_q_command, q, rtol=0, atol=1e-12)
        np.testing.assert_allclose(ticks.expert_tau_ff, tau, rtol=0, atol=1e-12)
        # ik_gravity's τ_ff is gravity: clearly nonzero, unlike what ik (τ_ff = 0) executed.
        assert np.abs(ticks.expert_tau_ff).max() > 1.0


def test_the_raw_command_is_the_drivers(dagger) -> None:
    expert_driven, controller_driven = _files(dagger)
    ticks = read_episode(expert_driven, controller=False, logs=False).ticks
    raw = [m.message for m in iter_messages(expert_driven, topics=[schemas.TOPIC_COMMAND])]
    np.testing.assert_array_equal([list(c.tau_ff) for c in raw], ticks.expert_tau_ff)
    raw = [m.message for m in iter_messages(controller_driven, topics=[schemas.TOPIC_COMMAND])]
    assert np.abs([list(c.tau_ff) for c in raw]).max() == 0.0  # ik drove


def test_expert_actions_are_the_labels(dagger) -> None:
    rec = read_episode(_files(dagger)[1], controller=False, logs=False)
    pieces = build_pieces(rec, ResampleConfig(), action_source="expert")
    label = np.concatenate([rec.ticks.expert_q_command, rec.ticks.expert_tau_ff], axis=1)
    np.testing.assert_array_equal(pieces.pieces[0].frames["action"], label.astype(np.float32))
    executed = build_pieces(rec, ResampleConfig()).pieces[0].frames["action"]
    assert np.abs(executed[:, 14:]).max() == 0.0  # the default stays what the motors got


def _provenance(root: Path) -> list[dict]:
    text = (root / "meta" / "provenance.jsonl").read_text(encoding="utf-8")
    return [json.loads(line) for line in text.splitlines()]


def test_convert_sessions_action_source_round_trip(dagger, tmp_path, capsys) -> None:
    root = tmp_path / "ds"
    argv = [str(dagger), "--root", str(root), "--repo-id", "local/dagger", "-q"]
    assert convert_main([*argv, "--action-source", "expert"]) == 0
    prov = _provenance(root)
    assert [p["action_source"] for p in prov] == ["expert", "expert"]
    assert [p["driver"] for p in prov] == ["expert", "controller"]
    # Appending executed actions to an expert-action dataset is refused, naming the flag.
    v1 = tmp_path / "v1"
    v1.mkdir()
    shutil.copy(V1_FILE, v1)
    capsys.readouterr()
    assert convert_main([str(v1), "--root", str(root), "--append", "-q"]) != 0
    assert "--action-source expert" in capsys.readouterr().err


def test_a_file_from_before_the_labels_still_converts(tmp_path, capsys) -> None:
    rec = read_episode(V1_FILE)
    assert rec.info.session["recording_format"] == "g1-teleop-mcap/1"
    assert rec.ticks.expert_q_command is None and len(rec.ticks) == 75
    root = tmp_path / "ds"
    assert convert_main([str(V1_FILE), "--root", str(root), "--repo-id", "local/v1", "-q"]) == 0
    assert [p["frames"] for p in _provenance(root)] == [75]
    capsys.readouterr()
    rc = convert_main(
        [str(V1_FILE), "--root", str(tmp_path / "e"), "--action-source", "expert", "-q"]
    )
    err = capsys.readouterr().err
    assert rc != 0 and "has no expert labels" in err and "--action-source executed" in err


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--beta", "0.5"], "no expert is set"),
        (["--expert", EXPERT, "--beta", "1.5"], "beta must be in [0, 1]"),
        (["--expert", "nonsense"], "nonsense"),
    ],
)
def test_bad_expert_flags_fail_with_a_message(tmp_path, capsys, flags, message) -> None:
    rc = record_main(["--out", str(tmp_path / "r"), "--episodes", "1", *flags])
    assert rc == 2
    assert message in capsys.readouterr().err


def test_labels_survive_a_crash_like_every_tick(dagger, tmp_path) -> None:
    """A labelled file cut mid-write (what a crash leaves) recovers with its labels: they ride
    in the same queue slot and message as the tick."""
    from recorders.recovery import recover_part

    src = _files(dagger)[1]
    part = tmp_path / "episode_000009.mcap.part"
    part.write_bytes(src.read_bytes()[: src.stat().st_size // 2])
    out = recover_part(part).output
    whole = read_episode(src, controller=False, logs=False).ticks
    cut = read_episode(out, controller=False, logs=False).ticks
    assert 0 < len(cut) < len(whole)
    np.testing.assert_array_equal(cut.expert_q_command, whole.expert_q_command[: len(cut)])
    np.testing.assert_array_equal(cut.expert_tau_ff, whole.expert_tau_ff[: len(cut)])
