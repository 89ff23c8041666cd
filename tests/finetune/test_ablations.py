"""The ablation switches of fine-tuning: a critic without privileged inputs, an actor from
scratch (ActorConfig.init), and the configurations they refuse."""

from __future__ import annotations

import pytest
import torch

from finetune.actor_critic import (
    ACTOR_VISIBLE,
    CRITIC_DIM,
    CRITIC_FEATURES,
    Critic,
    critic_input_mask,
)
from finetune.config import ActorConfig, CriticConfig, EnvConfig, FinetuneConfig, RewardConfig
from finetune.train import Learner


def _slices(keys: set[str]) -> list[slice]:
    out, start = [], 0
    for key, w in CRITIC_FEATURES:
        if key in keys:
            out.append(slice(start, start + w))
        start += w
    return out


def test_mask_keeps_only_what_the_actor_sees() -> None:
    m = critic_input_mask(False)
    assert m.shape == (CRITIC_DIM,)
    visible = sum(s.stop - s.start for s in _slices(set(ACTOR_VISIBLE)))
    assert float(m.sum()) == visible == 14 + 28 + 6  # vr, state, task
    assert bool((critic_input_mask(True) == 1).all())


def test_critic_without_privileged_inputs_ignores_them() -> None:
    torch.manual_seed(0)
    x = torch.randn(5, CRITIC_DIM)
    y = x.clone()
    hidden = {k for k, _ in CRITIC_FEATURES} - set(ACTOR_VISIBLE)
    for s in _slices(hidden):
        y[:, s] = torch.randn(5, s.stop - s.start) * 10.0
    plain = Critic((16,), privileged=False)
    assert torch.equal(plain(x), plain(y))
    full = Critic((16,), privileged=True)
    full.load_state_dict(plain.state_dict())  # the same weights: the mask is not saved
    assert (full(x) - full(y)).abs().max() > 1e-3


def test_scratch_actor_is_reinitialised_and_keeps_the_bc_buffers(tiny_policy, tmp_path) -> None:
    def learner(init: str, seed: int = 0) -> Learner:
        cfg = FinetuneConfig(
            policy=str(tiny_policy),
            out=str(tmp_path / init),
            env=EnvConfig(kind="vector", num_envs=2),
            actor=ActorConfig(init=init, bc_pull=0.0),
            reward=RewardConfig(imitation=0.0),
        )
        cfg.rollout.seed = seed
        return Learner(cfg, tiny_policy)

    bc, a, b = learner("bc"), learner("scratch"), learner("scratch")
    params = dict(bc.actor.policy.named_parameters())
    changed = [
        n
        for n, p in a.actor.policy.named_parameters()
        if n != "log_std" and not torch.equal(p, params[n])
    ]
    assert len(changed) >= len(params) // 2
    # Every weight matrix is new (LayerNorm gains and biases of an untrained BC may coincide).
    matrices = [n for n, p in params.items() if p.ndim >= 2]
    assert matrices and set(matrices) <= set(changed)
    for n, p in a.actor.policy.named_parameters():  # seeded: two runs start alike
        assert torch.equal(p, dict(b.actor.policy.named_parameters())[n])
    for n, buf in a.actor.policy.named_buffers():  # normalisation, scales: BC's
        assert torch.equal(buf, dict(bc.actor.policy.named_buffers())[n])


def test_scratch_with_a_bc_pull_or_imitation_is_refused() -> None:
    with pytest.raises(ValueError, match="reward.imitation .* actor.bc_pull .* to 0"):
        FinetuneConfig(policy="p", out="o", actor=ActorConfig(init="scratch"))
    with pytest.raises(ValueError, match="ActorConfig.init must be one of bc, scratch"):
        ActorConfig(init="random")
    with pytest.raises(ValueError, match="CriticConfig.privileged"):
        CriticConfig(privileged="no")  # type: ignore[arg-type]


def _script_flags(variant: str) -> list[str]:
    """The finetune-ppo options scripts/ppo-ablations gives ``variant`` (its ``flags``)."""
    import subprocess
    from pathlib import Path

    script = Path(__file__).parents[2] / "scripts" / "ppo-ablations"
    body = script.read_text()
    start = body.index("flags() {")
    fn = body[start : body.index("\n}\n", start) + 3]
    out = subprocess.run(
        ["bash", "-c", f"{fn}\nflags {variant}"], capture_output=True, text=True, check=False
    )
    assert out.returncode == 0, out.stderr
    return out.stdout.split()


@pytest.mark.parametrize(
    ("variant", "check"),
    [
        ("recipe", lambda c: c.actor.init == "bc" and c.critic.privileged),
        (
            "no_curriculum",
            lambda c: (
                c.curriculum.zero_stage_frac == 0
                and c.curriculum.alpha_start == 1
                and c.curriculum.step_down == 0
            ),
        ),
        ("no_smoothness", lambda c: c.reward.joint_acceleration == 0 == c.reward.joint_jerk),
        ("scratch", lambda c: c.actor.init == "scratch" and c.reward.imitation == 0),
        ("no_privileged", lambda c: not c.critic.privileged),
        ("mlp", lambda c: c.actor.init == "bc" and c.critic.privileged),  # recipe, MLP start
    ],
)
def test_ablation_script_flags_make_valid_configs(variant: str, check) -> None:
    from finetune.cli import build_parser, config_from_args

    args = build_parser().parse_args(["--policy", "p", "--out", "o", *_script_flags(variant)])
    cfg, _ = config_from_args(args)
    assert check(cfg)


def test_no_curriculum_keeps_every_level_at_one() -> None:
    from finetune.config import CurriculumConfig
    from finetune.curriculum import Curriculum, update_level

    c = CurriculumConfig(zero_stage_frac=0.0, alpha_start=1.0, step_down=0.0)
    cur = Curriculum(c, 3)
    assert cur.begin_iteration(0.0).tolist() == [1.0, 1.0, 1.0]
    assert update_level(c, 1.0, 0.5, 0.1) == 1.0  # a bad episode does not lower it


def test_mlp_variant_needs_an_mlp_core_policy(tmp_path) -> None:
    """Without MLP_BC (or with an LSTM folder) the script refuses before any run, naming the
    variable and how to make the policy."""
    import json
    import os
    import subprocess
    from pathlib import Path

    script = Path(__file__).parents[2] / "scripts" / "ppo-ablations"
    bc = tmp_path / "bc"
    bc.mkdir()
    (bc / "config.json").write_text(json.dumps({"type": "teleop_lstm", "core": "lstm"}))
    for mlp_bc in ("", str(bc)):
        env = {**os.environ, "VARIANTS": "mlp", "MLP_BC": mlp_bc, "OUT": str(tmp_path / "o")}
        out = subprocess.run(
            ["bash", str(script), str(bc)], capture_output=True, text=True, env=env, check=False
        )
        assert out.returncode == 2, out.stderr
        assert "needs MLP_BC=FOLDER" in out.stderr and "--policy.core=mlp" in out.stderr
        assert not (tmp_path / "o").exists()


def test_the_critic_starts_from_the_seed(tiny_policy, tmp_path) -> None:
    """Two runs with one seed (a run and its lr-0 control) start from the same critic; its
    initialisation once came from the unseeded global generator, so a control's critic warmed
    up differently (explained variance 0.01 against −0.32 at iteration 1) and its episodes
    parted from the run's before the actor had moved."""

    def critic(seed: int) -> dict[str, torch.Tensor]:
        cfg = FinetuneConfig(
            policy=str(tiny_policy), out=str(tmp_path / str(seed)), env=EnvConfig(kind="vector")
        )
        cfg.rollout.seed = seed
        torch.manual_seed(seed + 17)  # the global generator's state must not matter
        return Learner(cfg, tiny_policy).critic.state_dict()

    a, b, c = critic(0), critic(0), critic(1)
    weights = [k for k, v in a.items() if v.ndim >= 2]
    assert weights and all(torch.equal(a[k], b[k]) for k in a)
    assert all(not torch.equal(a[k], c[k]) for k in weights)
