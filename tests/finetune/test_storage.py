"""Recurrent storage: split at episode ends and every L ticks, pad, unpad; the carries stored
at segment starts reproduce the rollout's means in one sequence_mean call (also for the
``core="mlp"`` ablation, whose carries hold zeros in the LSTM fields)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import FakeVecEnv, make_tiny_policy_folder, tiny_spec

from finetune.rollout import RolloutRequest, RolloutWorker, WorkerSpec
from finetune.storage.rollout_storage import build_sequences, pad, split_segments, unpad


def test_split_pad_round_trip() -> None:
    rng = np.random.default_rng(0)
    t_len, n, seq = 23, 4, 6
    starts = rng.random((t_len, n)) < 0.15
    seg = split_segments(starts, seq)
    assert (seg.length >= 1).all() and (seg.length <= seq).all()
    assert seg.length.sum() == t_len * n
    for e, s, ln in zip(seg.env, seg.start, seg.length, strict=True):
        assert s % seq == 0 or starts[s, e]  # a piece begins at a cut
        inner = np.arange(s + 1, s + ln)
        assert not starts[inner, e].any() and not (inner % seq == 0).any()  # …and none inside
    x = rng.normal(size=(t_len, n, 3))
    padded = pad(x, seg)
    assert padded.shape == (len(seg.env), seg.max_length, 3)
    np.testing.assert_array_equal(unpad(padded, seg, t_len, n), x)


def test_segments_by_hand() -> None:
    starts = np.zeros((7, 1), bool)
    starts[3, 0] = True
    seg = split_segments(starts, 4)  # cuts at 0, 3 (episode), 4 (L)
    np.testing.assert_array_equal(seg.start, [0, 3, 4])
    np.testing.assert_array_equal(seg.length, [3, 1, 3])


def spec(policy_dir, n: int, seq: int) -> WorkerSpec:
    return tiny_spec(policy_dir, num_envs=n, steps_per_env=29, sequence_length=seq)


def assert_carries_reproduce_means(w: RolloutWorker, tr) -> None:
    """One sequence_mean call per stored sequence, from its stored carry, gives the rollout's
    means (1e-5) and log-probabilities (1e-4) on every valid tick."""
    zeros = np.zeros(tr.reward.shape)
    b = build_sequences(tr, w.actor.policy, zeros, zeros, zeros)
    with torch.no_grad():
        mean = w.actor.sequence_mean(b.vr, b.state, b.task, b.prev_action, b.carry)
    v = b.valid
    torch.testing.assert_close(mean[v], b.old_mean[v], atol=1e-5, rtol=0)
    lp = w.actor.log_prob(mean, b.action, b.mask)
    torch.testing.assert_close(lp[v], b.old_log_prob[v], atol=1e-4, rtol=1e-5)


@pytest.mark.parametrize("seq", [4, 7])
def test_stored_carries_reproduce_the_rollout_means(tiny_policy, seq: int) -> None:
    n = 3
    w = RolloutWorker(spec(tiny_policy, n, seq), env=FakeVecEnv(n))
    traj = w.collect(RolloutRequest(None, np.zeros(n), 0.5, noise_seed=0, reset_seed=3))
    traj2 = w.collect(RolloutRequest(None, np.zeros(n), 0.5, noise_seed=1))  # continues
    for tr in (traj, traj2):
        assert tr.episode_start.sum() > n  # episodes ended inside the rollout
        assert tr.terminated.any() and tr.truncated.any()
        assert_carries_reproduce_means(w, tr)
        # previous-action input: 0 at episode starts, the previous mean inside an episode (or
        # always 0 when the policy leaves the previous action out of its inputs)
        np.testing.assert_array_equal(tr.prev_action[tr.episode_start], 0.0)
        inside = ~tr.episode_start[1:]
        want = tr.mean[:-1] if w.actor.policy.config.prev_action_input else 0.0 * tr.mean[:-1]
        np.testing.assert_allclose(tr.prev_action[1:][inside], want[inside], atol=0)
        # released arms: the applied action is the mean on their dims
        rel = ~np.repeat(tr.active, 7, axis=-1)
        rel = np.concatenate([rel, rel], -1)
        np.testing.assert_array_equal(tr.action[rel], tr.mean[rel])
        assert not np.array_equal(tr.action[~rel], tr.mean[~rel])
    assert not traj2.episode_start[0].all()  # the second rollout continued the episodes


def test_joined_workers_keep_their_carries(tiny_policy) -> None:
    """Slots of two workers joined along N (as the backends do) still reproduce the means."""
    from finetune.storage.rollout_storage import Trajectories

    parts = []
    for seed in (1, 2):
        w = RolloutWorker(spec(tiny_policy, 2, 6), env=FakeVecEnv(2, lengths=(9, 4, 13)))
        w.collect(RolloutRequest(None, np.zeros(2), 0.5, noise_seed=seed, reset_seed=seed))
        parts.append(w.collect(RolloutRequest(None, np.zeros(2), 0.5, noise_seed=seed + 9)))
    tr = Trajectories.concat_envs(parts)
    assert tr.reward.shape == (29, 4) and tr.carries["h"].shape[2] == 4
    zeros = np.zeros(tr.reward.shape)
    b = build_sequences(tr, w.actor.policy, zeros, zeros, zeros)
    with torch.no_grad():
        mean = w.actor.sequence_mean(b.vr, b.state, b.task, b.prev_action, b.carry)
    torch.testing.assert_close(mean[b.valid], b.old_mean[b.valid], atol=1e-5, rtol=0)


@pytest.fixture(scope="module")
def tiny_mlp_policy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny policy with ``core="mlp"`` (the "MLP instead of LSTM" ablation)."""
    return make_tiny_policy_folder(
        tmp_path_factory.mktemp("bc_mlp") / "pretrained_model", core="mlp"
    )


def test_an_mlp_core_actor_reproduces_the_rollout_means(tiny_mlp_policy) -> None:
    """The MLP core through the unchanged fine-tuning code: its carries keep the LSTM fields
    as zeros of the same shape, and the stored carries reproduce the rollout's means."""
    n, seq = 3, 5
    w = RolloutWorker(spec(tiny_mlp_policy, n, seq), env=FakeVecEnv(n))
    assert w.actor.policy.config.core == "mlp" and w.actor.policy.lstm is None
    w.collect(RolloutRequest(None, np.zeros(n), 0.5, noise_seed=2, reset_seed=4))
    tr = w.collect(RolloutRequest(None, np.zeros(n), 0.5, noise_seed=3))  # continues
    assert tr.episode_start.sum() > n and not tr.episode_start[0].all()
    hidden = w.actor.policy.config.lstm_hidden
    assert tr.carries["h"].shape == (-(-29 // seq), 1, n, hidden)
    assert not tr.carries["h"].any() and not tr.carries["c"].any()
    assert_carries_reproduce_means(w, tr)
