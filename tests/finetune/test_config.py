"""The run configuration: defaults valid, bad values refused by name, JSON round trip."""

from __future__ import annotations

import pytest

from finetune.config import (
    ActorConfig,
    CriticConfig,
    CurriculumConfig,
    EnvConfig,
    FinetuneConfig,
    PPOConfig,
    RewardConfig,
    RolloutConfig,
)
from teleop_data.contract import TASKS


@pytest.mark.parametrize(
    ("cls", "kw", "match"),
    [
        (EnvConfig, {"kind": "gpu"}, "EnvConfig.kind.*auto, vector"),
        (EnvConfig, {"tasks": "dance"}, "EnvConfig.tasks.*dance"),
        (EnvConfig, {"num_envs": 0}, "EnvConfig.num_envs"),
        (EnvConfig, {"force_full_n": 0.0}, "EnvConfig.force_full_n"),
        (EnvConfig, {"force_full_n": float("inf")}, "EnvConfig.force_full_n"),
        (EnvConfig, {"physics_threads": 0}, "EnvConfig.physics_threads"),
        (RolloutConfig, {"backend": "mpi"}, "RolloutConfig.backend.*process, ray"),
        (RolloutConfig, {"steps_per_env": 1}, "RolloutConfig.steps_per_env"),
        (RolloutConfig, {"overlap_bc": "yes"}, "RolloutConfig.overlap_bc"),
        (ActorConfig, {"trainable": "lstm"}, "ActorConfig.trainable.*all, head, last_layer"),
        (ActorConfig, {"lr": 1.0}, "ActorConfig.lr"),
        (ActorConfig, {"kl_stop": 0.001}, "ActorConfig.kl_stop"),
        (ActorConfig, {"std_q_rad": -0.1}, "ActorConfig.std_q_rad"),
        (ActorConfig, {"clip": float("nan")}, "ActorConfig.clip"),
        (CriticConfig, {"hidden": []}, "CriticConfig.hidden"),
        (PPOConfig, {"gamma": 1.5}, "PPOConfig.gamma"),
        (PPOConfig, {"sequence_length": 1}, "PPOConfig.sequence_length"),
        (RewardConfig, {"torque": -1.0}, "RewardConfig.torque"),
        (CurriculumConfig, {"error_up_m": 0.1}, "CurriculumConfig.error_up_m"),
        (CurriculumConfig, {"floor_full_frac": 0.01}, "CurriculumConfig.floor_full_frac"),
    ],
)
def test_bad_values_are_refused_by_name(cls, kw: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        cls(**kw)


def test_defaults_tasks_and_round_trip(tmp_path) -> None:
    cfg = FinetuneConfig(policy="p", out="o", env=EnvConfig(tasks="all", num_envs=4))
    assert cfg.env.tasks == TASKS
    assert EnvConfig(tasks="door,pick_place").tasks == ("door", "pick_place")
    assert cfg.steps_per_iteration == 4 * 128
    cfg.save(tmp_path / "c.json")
    assert FinetuneConfig.load(tmp_path / "c.json") == cfg
    d = cfg.to_dict()
    d["ppo"]["epoch"] = 3
    with pytest.raises(ValueError, match="PPOConfig: unknown keys \\['epoch'\\]"):
        FinetuneConfig.from_dict(d)


def test_run_level_checks() -> None:
    with pytest.raises(ValueError, match="FinetuneConfig.policy"):
        FinetuneConfig(out="o")
    with pytest.raises(ValueError, match="FinetuneConfig.update_threads"):
        FinetuneConfig(policy="p", out="o", update_threads=0)
    with pytest.raises(ValueError, match="FinetuneConfig.torch_threads"):
        FinetuneConfig(policy="p", out="o", torch_threads=-1)
    with pytest.raises(ValueError, match="num_envs \\(5\\) must be a multiple of.*workers \\(2\\)"):
        FinetuneConfig(
            policy="p", out="o", env=EnvConfig(num_envs=5), rollout=RolloutConfig(workers=2)
        )
    assert ActorConfig(lr=0.0).lr == 0.0  # the frozen-actor control run


@pytest.mark.parametrize("mode", ["absolute", "relative"])
def test_default_std_is_picked_by_the_policy_action_mode(tmp_path, mode) -> None:
    """std_q_rad=None resolves to DEFAULT_STD_Q_RAD[action_mode] when the learner starts; the
    config (which the run then saves) holds the value, and the actor's std is that in rad."""
    import numpy as np
    from helpers import make_tiny_policy_folder

    from finetune.config import DEFAULT_STD_Q_RAD, EnvConfig, FinetuneConfig
    from finetune.train import Learner

    folder = make_tiny_policy_folder(tmp_path / "bc", action_mode=mode)
    cfg = FinetuneConfig(
        policy=str(folder), out=str(tmp_path / "o"), env=EnvConfig(kind="vector", num_envs=2)
    )
    assert cfg.actor.std_q_rad is None
    learner = Learner(cfg, folder)
    assert (
        cfg.actor.std_q_rad
        == DEFAULT_STD_Q_RAD[mode]
        == {"absolute": 0.02, "relative": 0.005}[mode]
    )
    std = learner.actor.physical_std()
    np.testing.assert_allclose(std[:14], cfg.actor.std_q_rad, rtol=1e-5)
    np.testing.assert_allclose(std[14:], cfg.actor.std_tau_nm, rtol=1e-5)
    assert FinetuneConfig.from_dict(cfg.to_dict()).actor.std_q_rad == cfg.actor.std_q_rad


def test_overlap_bc_reaches_the_worker_specs() -> None:
    from finetune.config import FinetuneConfig
    from finetune.rollout import config_worker_specs

    cfg = FinetuneConfig(policy="p", out="o")
    cfg.actor.std_q_rad = 0.02
    assert [s.overlap_bc for s in config_worker_specs(cfg, "p", 2)] == [False, False]
    cfg.rollout.overlap_bc = True
    assert [s.overlap_bc for s in config_worker_specs(cfg, "p", 2)] == [True, True]


def test_thread_counts_default_to_one_none_is_the_cores_and_saved(tmp_path) -> None:
    """torch_threads / update_threads default to 1 (they hold up beside other CPU-bound work);
    None resolves, when the learner starts, to the cores ÷ the workers and to the cores; the
    config the run saves holds them."""
    from helpers import make_tiny_policy_folder

    from finetune.train import Learner
    from teleop_data.vec_env import available_cores

    folder = make_tiny_policy_folder(tmp_path / "bc")
    assert (FinetuneConfig.torch_threads, FinetuneConfig.update_threads) == (1, 1)
    cfg = FinetuneConfig(
        policy=str(folder),
        out=str(tmp_path / "o"),
        env=EnvConfig(kind="vector", num_envs=2),
        torch_threads=None,
        update_threads=None,
    )
    Learner(cfg, folder)
    assert cfg.update_threads == available_cores() >= 1
    assert cfg.torch_threads == available_cores()  # one worker
    back = FinetuneConfig.from_dict(cfg.to_dict())
    assert (back.torch_threads, back.update_threads) == (cfg.torch_threads, cfg.update_threads)
    two = FinetuneConfig(
        policy=str(folder),
        out=str(tmp_path / "o2"),
        env=EnvConfig(kind="vector", num_envs=2),
        rollout=RolloutConfig(workers=2),
        torch_threads=None,
    )
    Learner(two, folder)
    assert two.torch_threads == max(1, available_cores() // 2)


def test_bench_threads_option() -> None:
    import argparse

    from benchmarks.bench_ppo import threads_arg

    assert threads_arg("1/2") == (1, 2)
    assert threads_arg("auto") == (None, None)
    for bad in ("0/1", "2", "a/b", "1/-1"):
        with pytest.raises(argparse.ArgumentTypeError, match="T/U.*auto"):
            threads_arg(bad)


def test_a_field_given_by_its_flag_and_by_set_is_refused() -> None:
    """--actor-lr 0 beside --set actor.lr=2e-5 once trained a "control" silently (--set won)."""
    from finetune.cli import build_parser, config_from_args

    base = ["--policy", "p", "--out", "o"]
    args = build_parser().parse_args(base + ["--actor-lr", "0", "--set", "actor.lr=2e-5"])
    with pytest.raises(ValueError, match=r"actor.lr is given twice, by --actor-lr and by --set"):
        config_from_args(args)
    top = build_parser().parse_args(base + ["--update-threads", "1", "--set", "update_threads=2"])
    with pytest.raises(ValueError, match=r"update_threads is given twice, by --update-threads"):
        config_from_args(top)
    ok = build_parser().parse_args(base + ["--actor-lr", "0", "--set", "actor.lr_min=2e-5"])
    cfg, _ = config_from_args(ok)
    assert cfg.actor.lr == 0.0 and cfg.actor.lr_min == 2e-5
