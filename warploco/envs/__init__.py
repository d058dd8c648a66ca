"""The batched H1 goal-following environment on MuJoCo Warp, its config and its rsl-rl adapter."""
