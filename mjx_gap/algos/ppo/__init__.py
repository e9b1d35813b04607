"""Compact PPO baseline on the same environment and networks (SPEC §10 stage-1 baseline)."""

from mjx_gap.algos.ppo.losses import gae, ppo_loss
from mjx_gap.algos.ppo.train import PPOConfig, make_ppo

__all__ = ["PPOConfig", "gae", "make_ppo", "ppo_loss"]
