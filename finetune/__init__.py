"""PPO fine-tuning of the BC ``teleop_lstm`` policy under a force curriculum (``finetune-ppo``).

Modules: :mod:`.config` (typed run configuration), :mod:`.envs` (the
batched env: ``teleop_data.vec_env``), :mod:`.actor_critic` (the BC policy as
actor, the asymmetric critic), :mod:`.rewards`, :mod:`.curriculum`, :mod:`.rollout`
(collection; in-process, process and Ray backends), :mod:`.storage.rollout_storage`
(sequences), :mod:`.algorithms.ppo` (GAE and the update), :mod:`.train` (the learner loop),
:mod:`.checkpoint` (atomic checkpoints), :mod:`.cli`. Its learning curves are
``reporting.ppo_curves``, its throughput benchmark ``benchmarks.bench_ppo``. Decisions:
docs/design.md § Fine-tuning.
"""
