"""rsl-rl adapter: :class:`H1GoalEnv` as an ``rsl_rl.env.VecEnv``.

rsl-rl's PPO keeps a reference to the observation it acted on and only copies it into the rollout
storage after ``env.step`` returned. The env's observation buffers are overwritten in place by
every step, so :meth:`RslRlVecEnv.step` hands out copies (one device copy of the two groups per
step); rewards and dones are copied by rsl-rl itself but are copied here too for safety.
"""

from __future__ import annotations

import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from warploco.envs.h1_goal import H1GoalEnv


class RslRlVecEnv(VecEnv):
    """Wrap an :class:`H1GoalEnv` for rsl-rl's ``OnPolicyRunner``.

    Observation groups: ``"policy"`` (num_envs, 72) and ``"critic"`` (num_envs, 88).
    ``extras["time_outs"]``: (num_envs,) bool, envs whose episode ended by a time-out (PPO
    bootstraps those). ``extras["log"]``: per-term reward means, goal errors, episode statistics of
    finished episodes and counters (:meth:`H1GoalEnv.log_metrics`), every ``log_interval`` steps.
    """

    def __init__(self, env: H1GoalEnv, *, log_interval: int = 1) -> None:
        if log_interval < 1:
            raise ValueError(f"log_interval must be >= 1, got {log_interval}")
        self.env = env
        self.num_envs = env.num_envs
        self.num_actions = env.layout.num_actions
        self.max_episode_length = env.max_episode_length
        self.device = env.torch_device
        self.cfg = env.cfg
        self.log_interval = log_interval
        self._steps = 0

    @property
    def episode_length_buf(self) -> torch.Tensor:
        """Steps taken in the current episode. Shape: (num_envs,). Assigning writes in place."""
        return self.env.episode_length_t

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        # rsl-rl assigns a new tensor (random initial episode lengths); keep the env's buffer.
        self.env.episode_length_t.copy_(value.to(self.env.episode_length_t.dtype))

    def get_observations(self) -> TensorDict:
        """Current observations (copies). Groups "policy" (num_envs, 72), "critic" (num_envs, 88)."""
        return self._obs()

    def _obs(self) -> TensorDict:
        obs = self.env.obs
        return TensorDict(
            {"policy": obs["policy"].clone(), "critic": obs["critic"].clone()},
            batch_size=[self.num_envs],
            device=self.device,
        )

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        """One policy step. Returns (obs, rewards (num_envs,), dones (num_envs,) long, extras)."""
        _, reward, _, time_out = self.env.step(actions)
        dones = self.env.reset_t.to(torch.long)  # terminated | time_out, set by the step
        extras: dict = {"time_outs": time_out.clone()}
        self._steps += 1
        if self._steps % self.log_interval == 0:
            extras["log"] = self.env.log_metrics()
        return self._obs(), reward.clone(), dones, extras
