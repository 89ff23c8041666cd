"""Rollout storage of PPO fine-tuning."""
