"""Hand-off without collapse: the actor is the BC policy (mean = select_action), its frozen
normalisation equals the processors, the std starts in physical units, released arms are
masked out of the log-probability."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from finetune.actor_critic import (
    Actor,
    Normaliser,
    arm_mask,
    carry_rows,
    carry_set_rows,
    load_pretrained,
    start_carry,
)


@pytest.fixture(scope="module")
def loaded(tiny_policy):
    policy, pre, post = load_pretrained(tiny_policy)
    return policy, pre, post, Normaliser.from_processors(pre, post)


def frames(n: int, b: int, seed: int = 0) -> list[dict[str, torch.Tensor]]:
    g = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(n):
        vr = torch.randn(b, 2, 7, generator=g)
        vr[..., :3] *= 0.1
        vr[..., 3:] /= vr[..., 3:].norm(dim=-1, keepdim=True)
        hand = vr.clone()
        hand[..., :3] += 0.03 * torch.randn(b, 2, 3, generator=g)
        out.append(
            {
                "observation.vr": vr.reshape(b, 14),
                "observation.hand": hand.reshape(b, 14),
                "observation.state": torch.randn(b, 28, generator=g),
                "observation.task": torch.rand(b, 6, generator=g),
            }
        )
    return out


def test_actor_mean_equals_select_action(loaded) -> None:
    policy, _, _, norm = loaded
    actor = Actor(policy, norm)
    fs = frames(20, 3)
    policy.reset()
    ref = torch.stack([policy.select_action(f) for f in fs], 1)  # (B, T, 28)
    # rollout path: explicit carry from the episode-start carry
    carry = start_carry(policy, fs[0]["observation.vr"], fs[0]["observation.state"])
    step = []
    prev = []
    for f in fs:
        prev.append(carry.last_action)
        ctx = actor.context(f["observation.task"], f["observation.vr"], f["observation.hand"])
        m, carry = actor.step(f["observation.vr"], f["observation.state"], ctx, carry)
        step.append(m)
    step = torch.stack(step, 1)
    torch.testing.assert_close(step, ref, atol=1e-6, rtol=0)
    # update path: one sequence_mean call from the same start carry, split in two halves
    seq = {k: torch.stack([f[k] for f in fs], 1) for k in fs[0]}
    prev = torch.stack(prev, 1)
    c0 = start_carry(policy, fs[0]["observation.vr"], fs[0]["observation.state"])
    with torch.no_grad():
        ctx = actor.context(seq["observation.task"], seq["observation.vr"], seq["observation.hand"])
        mean = actor.sequence_mean(seq["observation.vr"], seq["observation.state"], ctx, prev, c0)
    torch.testing.assert_close(mean, ref, atol=1e-6, rtol=0)


def test_normaliser_equals_the_processors(loaded) -> None:
    _, pre, post, norm = loaded
    rng = np.random.default_rng(0)
    state = rng.normal(0.0, 0.5, (5, 28)).astype(np.float32)
    batch = {
        "observation.state": torch.from_numpy(state),
        "observation.vr": torch.zeros(5, 14),
        "observation.task": torch.zeros(5, 6),
    }
    ref = pre(batch)["observation.state"].numpy()
    np.testing.assert_allclose(norm.state(state), ref, atol=1e-6, rtol=0)
    a = rng.normal(size=(5, 28)).astype(np.float32)
    phys = post(torch.from_numpy(a)).numpy()
    np.testing.assert_allclose(norm.action_to_physical(a), phys, atol=1e-5, rtol=1e-6)
    np.testing.assert_allclose(norm.action_to_normalised(phys), a, atol=1e-5)


def test_std_is_initialised_in_physical_units(loaded) -> None:
    policy, _, _, norm = loaded
    actor = Actor(policy, norm)
    actor.init_std(0.02, 0.5)
    std = actor.physical_std()
    np.testing.assert_allclose(std[:14], 0.02, rtol=1e-5)
    np.testing.assert_allclose(std[14:], 0.5, rtol=1e-5)
    # action std of the tiny stats: 0.25 rad and 2 N·m → normalised 0.08 and 0.25
    np.testing.assert_allclose(policy.std.detach().numpy()[[0, 20]], [0.08, 0.25], rtol=1e-5)


def test_arm_mask_layout() -> None:
    m = arm_mask(torch.tensor([[True, False]]))[0]
    assert m[:7].all() and m[14:21].all() and not m[7:14].any() and not m[21:].any()


def test_released_arms_are_out_of_the_log_probability(loaded) -> None:
    policy, _, _, norm = loaded
    actor = Actor(policy, norm)
    actor.init_std(0.02, 0.5)
    g = torch.Generator().manual_seed(1)
    mean = torch.randn(4, 28, generator=g)
    action = mean + 0.1 * torch.randn(4, 28, generator=g)
    active = torch.tensor([[True, False], [False, True], [True, True], [False, False]])
    mask = arm_mask(active).float()
    lp = actor.log_prob(mean, action, mask)
    # changing the released arms' dims changes nothing
    other = torch.where(mask.bool(), action, action + 5.0)
    torch.testing.assert_close(actor.log_prob(mean, other, mask), lp)
    # by hand: Σ over engaged dims of −(a − μ)²/2σ² − log σ − ½ log 2π
    s = policy.std.detach()
    by_hand = -((action - mean) ** 2) / (2 * s**2) - s.log() - 0.5 * math.log(2 * math.pi)
    torch.testing.assert_close(lp, (by_hand * mask).sum(-1), atol=1e-4, rtol=1e-6)
    assert lp[3] == 0.0
    assert actor.entropy(mask)[3] == 0.0


def test_carry_row_helpers(loaded) -> None:
    policy = loaded[0]
    fs = frames(1, 3)[0]
    c = start_carry(policy, fs["observation.vr"], fs["observation.state"])
    c = type(c)(*(t + torch.rand_like(t) for t in c))
    new = start_carry(policy, fs["observation.vr"][:1], fs["observation.state"][:1])
    out = carry_set_rows(c, np.array([2]), new)
    for a, b in zip(carry_rows(out, [2]), new, strict=True):
        torch.testing.assert_close(a, b)
    for a, b in zip(carry_rows(out, [0, 1]), carry_rows(c, [0, 1]), strict=True):
        torch.testing.assert_close(a, b)


@pytest.fixture(scope="module")
def torque_policy(tmp_path_factory) -> str:
    """A tiny policy that reads observation.effort and observation.disturbance."""
    from helpers import make_tiny_policy_folder

    folder = tmp_path_factory.mktemp("torque") / "pretrained_model"
    return str(make_tiny_policy_folder(folder, effort_input=True, disturbance_input=True))


def test_the_torque_inputs_are_normalised_as_the_processors_do(torque_policy, tiny_policy) -> None:
    policy, pre, post = load_pretrained(torque_policy)
    norm = Normaliser.from_processors(pre, post)
    rng = np.random.default_rng(3)
    x = {k: rng.normal(0.0, 3.0, (4, 14)).astype(np.float32) for k in ("effort", "disturbance")}
    batch = {
        "observation.state": torch.zeros(4, 28),
        "observation.vr": torch.zeros(4, 14),
        "observation.task": torch.zeros(4, 6),
        **{f"observation.{k}": torch.from_numpy(v) for k, v in x.items()},
    }
    out = pre(batch)
    for k, v in x.items():
        got = norm.extra_input(f"observation.{k}", torch.from_numpy(v))
        torch.testing.assert_close(got, out[f"observation.{k}"], atol=1e-5, rtol=1e-6)
    plain = Normaliser.from_processors(*load_pretrained(tiny_policy)[1:])
    with pytest.raises(ValueError, match="has no statistics for it"):
        plain.extra_input("observation.effort", torch.zeros(1, 14))


def test_the_worker_runs_one_observer_per_slot(torque_policy) -> None:
    """observation.disturbance in the rollout: each slot's own DisturbanceFeature over that
    slot's observations, restarted where its episode starts (the env does not provide it)."""
    from helpers import FakeVecEnv, tiny_spec

    from finetune.rollout import RolloutWorker
    from teleop_data.dob import DisturbanceFeature

    w = RolloutWorker(
        tiny_spec(torque_policy, num_envs=3, steps_per_env=8, sequence_length=4),
        env=FakeVecEnv(3),
    )
    ref = [DisturbanceFeature() for _ in range(3)]
    rng = np.random.default_rng(0)
    for t in range(6):
        obs = {
            "observation.state": rng.normal(0.0, 0.3, (3, 28)),
            "observation.effort": rng.normal(0.0, 2.0, (3, 14)),
        }
        starts = np.array([t == 0, t in (0, 3), t == 0])
        w._add_disturbance(obs, starts)
        for k in range(3):
            if starts[k]:
                ref[k].reset()
            want = ref[k].update(obs["observation.state"][k], obs["observation.effort"][k])
            np.testing.assert_array_equal(
                obs["observation.disturbance"][k], want.astype(np.float32)
            )
    assert np.abs(obs["observation.disturbance"]).max() > 0.0


def test_the_worker_runs_one_ik_per_slot(tmp_path) -> None:
    """observation.ik in the rollout: each slot's ArmIK restarted from the measured joints at
    an episode start, else told the command the env executed, then solving for the slot's
    targets with its active arms, as PolicyController does."""
    from helpers import FakeVecEnv, make_tiny_policy_folder, tiny_spec

    from finetune.rollout import RolloutWorker
    from teleop_data.contract import unpack_vr
    from teleop_data.ik import ArmIK

    folder = make_tiny_policy_folder(
        tmp_path / "pretrained_model", ik_input=True, action_mode="ik_residual"
    )
    w = RolloutWorker(
        tiny_spec(folder, num_envs=2, steps_per_env=8, sequence_length=4), env=FakeVecEnv(2)
    )
    ref = [ArmIK() for _ in range(2)]
    env = FakeVecEnv(2)
    obs, info = env.reset(seed=1)
    home = np.asarray(ArmIK().q)
    info["q"] = np.tile(home, (2, 1))
    info["q_command"] = info["q"] + 0.01
    for t in range(4):
        starts = np.array([t == 0, t in (0, 2)])
        w._add_ik(obs, info, starts)
        for k in range(2):
            if starts[k]:
                ref[k].reset(info["q"][k])
            else:
                ref[k].follow(info["q_command"][k])
            pos, quat = unpack_vr(np.asarray(obs["observation.vr"][k], dtype=float))
            want = ref[k].solve(pos, quat, active=info["active"][k])
            np.testing.assert_array_equal(obs["observation.ik"][k], want.astype(np.float32))
        info["q_command"] = np.asarray(obs["observation.ik"], dtype=float)
    assert np.abs(obs["observation.ik"] - home).max() > 1e-3  # the targets moved the solution
