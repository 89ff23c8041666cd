"""GAE and the bootstrap rules against numbers computed by hand (γ = 0.9, λ = 0.5)."""

from __future__ import annotations

import numpy as np
import pytest

from finetune.algorithms.ppo import explained_variance, gae, next_values_of

GAMMA, LAM = 0.9, 0.5
REWARDS = np.array([[1.0], [2.0], [3.0]])
VALUES = np.array([[0.5], [1.0], [1.5]])
LAST = np.array([2.0])  # V(obs after the rollout)
FINAL = np.array([[0.0], [4.0], [0.0]])  # V(final obs) where an episode was cut at tick 1


def run(terminated: list[bool], truncated: list[bool]) -> tuple[np.ndarray, np.ndarray]:
    term = np.array(terminated)[:, None]
    trunc = np.array(truncated)[:, None]
    nxt = next_values_of(VALUES, FINAL, LAST, term, trunc)
    return gae(REWARDS, VALUES, nxt, term, trunc, GAMMA, LAM)


def test_no_episode_end_bootstraps_from_the_last_observation() -> None:
    # δ = 1 + .9·1 − .5 = 1.4, 2 + .9·1.5 − 1 = 2.35, 3 + .9·2 − 1.5 = 3.3
    # A2 = 3.3, A1 = 2.35 + .45·3.3 = 3.835, A0 = 1.4 + .45·3.835 = 3.12575
    adv, ret = run([False] * 3, [False] * 3)
    np.testing.assert_allclose(adv[:, 0], [3.12575, 3.835, 3.3], atol=1e-12)
    np.testing.assert_allclose(ret[:, 0], [3.62575, 4.835, 4.8], atol=1e-12)


def test_termination_does_not_bootstrap() -> None:
    # tick 1 ends the episode (operator): δ1 = 2 − 1 = 1, no recursion from tick 2
    # A2 = 3.3 (next episode), A1 = 1.0, A0 = 1.4 + .45·1 = 1.85
    adv, _ = run([False, True, False], [False] * 3)
    np.testing.assert_allclose(adv[:, 0], [1.85, 1.0, 3.3], atol=1e-12)


def test_truncation_bootstraps_from_the_final_observation() -> None:
    # tick 1 hits the time limit, V(final obs) = 4: δ1 = 2 + .9·4 − 1 = 4.6, no recursion
    # A1 = 4.6, A0 = 1.4 + .45·4.6 = 3.47
    adv, _ = run([False] * 3, [False, True, False])
    np.testing.assert_allclose(adv[:, 0], [3.47, 4.6, 3.3], atol=1e-12)


def test_next_values_rules() -> None:
    term = np.array([[False], [True], [False]])
    trunc = np.array([[True], [False], [False]])
    nxt = next_values_of(VALUES, FINAL + 7.0, LAST, term, trunc)
    np.testing.assert_allclose(nxt[:, 0], [7.0, 0.0, 2.0])


def test_slots_are_independent() -> None:
    r = np.concatenate([REWARDS, REWARDS], 1)
    v = np.concatenate([VALUES, VALUES], 1)
    term = np.array([[False, False], [False, True], [False, False]])
    trunc = np.zeros_like(term)
    nxt = next_values_of(v, np.zeros_like(v), np.array([2.0, 2.0]), term, trunc)
    adv, _ = gae(r, v, nxt, term, trunc, GAMMA, LAM)
    np.testing.assert_allclose(adv[:, 0], [3.12575, 3.835, 3.3], atol=1e-12)
    np.testing.assert_allclose(adv[:, 1], [1.85, 1.0, 3.3], atol=1e-12)


def test_explained_variance() -> None:
    y = np.array([1.0, 2.0, 3.0, 4.0])
    assert explained_variance(y, y) == pytest.approx(1.0)
    assert explained_variance(np.full(4, y.mean()), y) == pytest.approx(0.0)
    # residual [0.5, -0.5, 0.5, -0.5]: var 0.25 over var(y) = 1.25 → 0.8
    assert explained_variance(y - [0.5, -0.5, 0.5, -0.5], y) == pytest.approx(0.8)
    assert np.isnan(explained_variance(y, np.ones(4)))
