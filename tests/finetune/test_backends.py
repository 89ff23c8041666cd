"""Rollout collection is one function on any backend: the Ray backend (local ray.init of 2
CPUs) and the process backend give the same trajectories for the same seeds."""

from __future__ import annotations

import importlib.util
import os
from dataclasses import fields

import numpy as np
import pytest
from helpers import tiny_spec_fields

from finetune.rollout import (
    ProcessBackend,
    RayBackend,
    RolloutRequest,
    import_ray,
    worker_specs,
)
from finetune.storage.rollout_storage import Trajectories

HAVE_RAY = importlib.util.find_spec("ray") is not None


def specs(policy_dir):
    kw = tiny_spec_fields(
        policy_dir, tasks=("door", "pick_place"), steps_per_env=12, sequence_length=5
    )
    del kw["first_slot"]  # worker_specs sets it per worker
    return worker_specs(2, 1, **kw)


def assert_same(a: Trajectories, b: Trajectories) -> None:
    for f in fields(Trajectories):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, dict):
            assert x.keys() == y.keys()
            for k in x:
                np.testing.assert_array_equal(x[k], y[k], err_msg=f"{f.name}.{k}")
        elif isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y, err_msg=f.name)
        else:
            assert x == y, f.name


@pytest.mark.skipif(
    not HAVE_RAY,
    reason="ray is not installed (optional extra: uv sync "
    "--extra ray); the Ray backend test needs it",
)
def test_ray_and_process_backends_give_the_same_trajectories(tiny_policy) -> None:
    ray = import_ray()  # (with Ray's `uv run` worker hook off)
    sp = specs(tiny_policy)
    first = RolloutRequest(None, np.array([0.0, 0.3]), 0.5, noise_seed=7, reset_seed=11)
    then = RolloutRequest(None, np.array([0.2, 0.3]), 0.6, noise_seed=8)  # episodes continue
    pb = ProcessBackend(sp)
    try:
        a1, a2 = pb.collect(first), pb.collect(then)
    finally:
        pb.close()
    os.environ.setdefault("RAY_raylet_start_wait_time_s", "120")  # a loaded machine starts slowly
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        rb = RayBackend(sp)
        b1, b2 = rb.collect(first), rb.collect(then)
        rb.close()
    finally:
        ray.shutdown()
    assert_same(a1, b1)
    assert_same(a2, b2)
    assert not np.array_equal(a1.reward, a2.reward)
