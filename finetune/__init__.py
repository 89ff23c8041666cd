"""PPO fine-tuning of the BC ``teleop_lstm`` policy under a force curriculum (``finetune-ppo``).

Modules: :mod:`.config` (typed run configuration), :mod:`.standin_env` / :mod:`.envs` (the
batched env: ``teleop_data.vec_env`` or the stand-in), :mod:`.actor_critic` (the BC policy as
actor, the asymmetric critic), :mod:`.rewards`, :mod:`.curriculum`, :mod:`.rollout`
(collection; in-process, process and Ray backends), :mod:`.storage.rollout_storage`
(sequences), :mod:`.algorithms.ppo` (GAE and the update), :mod:`.train` (the learner loop),
:mod:`.checkpoint` (atomic checkpoints), :mod:`.cli`, :mod:`.plot` (learning curves),
:mod:`.bench` (throughput). Decisions: docs/design.md § Fine-tuning.
"""
