"""PPO fine-tuning of the BC ``teleop_lstm`` policy under a force curriculum (``finetune-ppo``).

Modules: :mod:`.config` (typed run configuration), :mod:`.standin_env` / :mod:`.envs` (the
batched env), :mod:`.actor_critic` (the BC policy as actor, the asymmetric critic),
:mod:`.rewards`, :mod:`.curriculum`, :mod:`.rollout` (collection, process and Ray backends),
:mod:`.storage.rollout_storage` (sequences), :mod:`.algorithms.ppo` (GAE and the update),
:mod:`.train` (the learner loop, checkpoints), :mod:`.cli`, :mod:`.plot`.
"""
