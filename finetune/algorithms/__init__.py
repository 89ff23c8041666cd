"""Learning algorithms of fine-tuning (PPO)."""
