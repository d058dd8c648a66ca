"""PPO fine-tuning (rsl-rl) and evaluation."""
