"""The learning-curve script draws a PNG from a log (skipped without matplotlib)."""

from __future__ import annotations

import importlib.util
import json

import pytest

from finetune.rewards import TERMS
from reporting.ppo_curves import main, reward_terms, smooth


@pytest.mark.skipif(
    importlib.util.find_spec("matplotlib") is None,
    reason="matplotlib is not installed (uv sync)",
)
def test_plot_writes_a_png(tmp_path) -> None:
    recs = []
    for i in range(3):
        r = {
            "iteration": i + 1,
            "steps": 64 * (i + 1),
            "reward_mean": -1.0 + 0.1 * i,
            "tracking_position_m": 0.03,
            "success_rate": None if i == 0 else 0.5,
            "alpha": {"mean": 0.1 * i, "p10": 0.0, "p90": 0.2 * i},
            "kl": 0.01,
            "approx_kl": 0.008,
            "clip_fraction": 0.1,
            "explained_variance": 0.2 * i,
            "steps_per_s": 500.0,
            "rollout_s": 1.0,
            "update_s": 0.5,
        }
        r.update({f"reward_weighted/{k}": -0.1 for k in TERMS})
        recs.append(r)
    assert reward_terms(recs) == list(TERMS)  # the log's own order: finetune writes TERMS
    log = tmp_path / "train_log.jsonl"
    log.write_text("".join(json.dumps(r) + "\n" for r in recs) + '{"cut by a ki')
    assert main([str(tmp_path)]) == 0
    png = tmp_path / "learning_curves.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    (tmp_path / "empty.jsonl").write_text("")
    assert main([str(tmp_path / "empty.jsonl")]) == 2
    # several runs: one comparison PNG; --out required, labels unique
    cmp = tmp_path / "cmp.png"
    assert main([f"a={tmp_path}", f"b={log}", "--out", str(cmp), "--smooth", "2"]) == 0
    assert cmp.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main([str(tmp_path), str(log)]) == 2  # no --out
    assert main([str(tmp_path), str(log), "--out", str(cmp)]) == 2  # both labelled by the folder


def test_smooth_is_a_trailing_mean_over_finite_values() -> None:
    nan = float("nan")
    got = smooth([nan, 1.0, 3.0, nan, 5.0], 2)
    assert got[0] != got[0]  # NaN before the first value
    assert got[1:] == [1.0, 2.0, 2.0, 4.0]
