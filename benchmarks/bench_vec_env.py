"""Throughput of the batched environment (``G1TeleopVecEnv``) beside its own physics floor.

For each task and N ∈ {1, 8, 32, 64}: env steps/s (N × control ticks per second) of
``G1TeleopVecEnv.step`` with a fixed action (hold the reset pose), and in the same run, on the
same ``mujoco.batch.Batch`` (same N, same threads), the physics-only floor: ``Batch.step(nstep=5)``
per control tick, nothing else. Each is the median of ``--reps`` blocks, env and floor blocks
alternating so that both see the same load. With ``--policy`` also env + a batched forward of
the default-size ``teleop_lstm`` (fp32, no gradients, random weights), the loop PPO runs.

    uv run python -m benchmarks.bench_vec_env [--tasks all] [--ns 1,8,32,64] [--policy] [--write]

``--write`` replaces this benchmark's section of docs/benchmarks.md. The machine is shared:
the load average (``uptime``) before and after goes beside the numbers.
"""

from __future__ import annotations

import argparse
import logging
import os
import time

import numpy as np

from benchmarks.common import machine, write_section
from teleop_data.contract import POLICY_INPUTS, TASKS
from teleop_data.vec_env import G1TeleopVecEnv, available_cores

SECTION = "vec-env"


def _load() -> str:
    return " / ".join(f"{x:.2f}" for x in os.getloadavg())


def _policy(n: int):
    """A default-size teleop_lstm with random weights and a (N, ·) forward of the contract
    inputs; returns a callable obs → action (N, 28) numpy."""
    import torch
    from lerobot_policy_teleop_lstm.configuration_teleop_lstm import (
        TeleopLSTMConfig,
        contract_policy_features,
    )
    from lerobot_policy_teleop_lstm.modeling_teleop_lstm import TeleopLSTMPolicy

    inputs, outputs = contract_policy_features()
    cfg = TeleopLSTMConfig(device="cpu", input_features=inputs, output_features=outputs)
    policy = TeleopLSTMPolicy(cfg).eval()
    policy.reset()

    def act(obs: dict[str, np.ndarray]) -> np.ndarray:
        with torch.no_grad():
            batch = {k: torch.from_numpy(obs[k]) for k in POLICY_INPUTS}
            return policy.select_action(batch).numpy()

    return act, sum(p.numel() for p in policy.parameters())


def _block(fn, ticks: int) -> float:
    t0 = time.perf_counter()
    for _ in range(ticks):
        fn()
    return time.perf_counter() - t0


def bench(task: str, n: int, threads: int, reps: int, with_policy: bool) -> dict:
    env = G1TeleopVecEnv(num_envs=n, tasks=task, nthread=threads)
    obs, info = env.reset(seed=0)
    hold = np.concatenate([info["q"], np.zeros((n, 14))], axis=1)
    batch = env._groups[0][2].batch
    ticks = int(np.clip(2400 // n, 30, 400))
    state = {"obs": obs}

    def env_step() -> None:
        state["obs"] = env.step(hold)[0]

    act = None
    if with_policy:
        act, _ = _policy(n)

    def env_policy_step() -> None:
        act(state["obs"])
        state["obs"] = env.step(hold)[0]

    for _ in range(10):
        env_step()
        batch.step(nstep=5)
    out: dict[str, list[float]] = {"env": [], "floor": [], "policy": []}
    for _ in range(reps):
        out["env"].append(n * ticks / _block(env_step, ticks))
        out["floor"].append(n * ticks / _block(lambda: batch.step(nstep=5), ticks))
        if with_policy:
            out["policy"].append(n * ticks / _block(env_policy_step, ticks))
    return {k: float(np.median(v)) if v else float("nan") for k, v in out.items()}


def bench_single(task: str, reps: int) -> float:
    """G1TeleopEnv steps/s with the same fixed action (the environment this one replaces)."""
    from teleop_data.env import G1TeleopEnv

    env = G1TeleopEnv(task)
    env.reset(seed=0)
    hold = np.concatenate([env.sim.joint_state()[0], np.zeros(14)])
    for _ in range(10):
        env.step(hold)
    ticks = 300
    return float(np.median([ticks / _block(lambda: env.step(hold), ticks) for _ in range(reps)]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--tasks", default="all", help="task names, comma-separated, or 'all'")
    ap.add_argument("--ns", default="1,8,32,64", help="numbers of envs, comma-separated")
    ap.add_argument("--threads", type=int, default=None, help="batch threads (default: cores)")
    ap.add_argument("--reps", type=int, default=3, help="blocks per measurement (median)")
    ap.add_argument("--policy", action="store_true", help="also env + teleop_lstm forward")
    ap.add_argument("--write", action="store_true", help="write docs/benchmarks.md section")
    args = ap.parse_args()
    logging.getLogger("teleop_data.safety").setLevel(logging.ERROR)
    tasks = TASKS if args.tasks == "all" else tuple(args.tasks.split(","))
    ns = [int(x) for x in args.ns.split(",")]
    threads = args.threads or available_cores()
    if args.policy:
        import torch

        torch.set_num_threads(1)
    load_before = _load()
    rows = []
    singles = {}
    for task in tasks:
        singles[task] = bench_single(task, args.reps)
        print(f"{task}: G1TeleopEnv {singles[task]:,.0f} steps/s", flush=True)
        for n in ns:
            r = bench(task, n, threads, args.reps, args.policy)
            ratio = r["env"] / r["floor"]
            line = [task, str(n), f"{r['env']:,.0f}", f"{r['floor']:,.0f}", f"{ratio:.2f}"]
            if args.policy:
                line.append(f"{r['policy']:,.0f}")
            rows.append(line)
            print(" | ".join(line), flush=True)
    load_after = _load()
    header = ["task", "N", "env steps/s", "physics floor steps/s", "env / floor"]
    if args.policy:
        header.append("env + teleop_lstm steps/s")
    table = "\n".join(
        ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        + ["| " + " | ".join(r) + " |" for r in rows]
    )
    body = f"""## Batched environment (`benchmarks/bench_vec_env.py`)

Machine: {machine()}; batch threads {threads}; load average (1/5/15 min) {load_before} before,
{load_after} after (the machine is shared with other agents). Medians of {args.reps} blocks;
env and floor blocks alternate in one run. Fixed action (hold the reset pose).
"env steps/s" = N × control ticks (50 Hz) per second of `G1TeleopVecEnv.step`; the floor is
`Batch.step(nstep=5)` per tick on the same batch. The policy column adds a batched forward of
the default-size `teleop_lstm` (fp32, no gradients, one torch thread) per tick.

{table}

Same run, `G1TeleopEnv.step` (one episode, one process) with the same action:
{", ".join(f"{t} {v:,.0f} steps/s" for t, v in singles.items())}.
"""
    print(f"load before {load_before}, after {load_after}")
    if args.write:
        write_section(SECTION, body)


if __name__ == "__main__":
    main()
