"""Policies of run directories: the actor networks behind one interface (``ActorSpec``), the deterministic
``Policy`` that evaluation and deployment fly, and loading them from a checkpoint."""

from __future__ import annotations

import dataclasses
import functools
import os

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np

from mjx_gap.config import QPGConfig
from mjx_gap.env import LOWDIM_DIM, PRIVILEGED_DIM
from mjx_gap.networks import Actor, Critic, RunningStats, VisualActor
from mjx_gap.rundir import load_config


class ActorSpec:
    """One interface over the expert MLP and the visual CNN+GRU actor:
    ``apply(params, obs, stats, carry) -> (μ, log σ, carry)`` on one world or a batch."""

    def __init__(self, cfg: QPGConfig):
        hover = cfg.env.params.hover_action
        bias = (float(np.arctanh(hover[0])), 0.0, 0.0, 0.0)
        self.visual = cfg.net.actor == "visual"
        if self.visual:
            self.net = VisualActor(
                features=cfg.net.visual_features,
                moments=cfg.net.visual_moments,
                mean_bias=bias,
                log_std_init=cfg.net.log_std_init,
            )
            self.carry_dim = self.net.gru
            self.mask_shape = cfg.env.rig.shape
        else:
            self.net = Actor(cfg.net.hidden, bias, cfg.net.log_std_init, cfg.net.layer_norm)
            self.carry_dim = 0

    def init(self, key):
        if self.visual:
            return self.net.init(key, jnp.zeros(self.mask_shape), jnp.zeros(LOWDIM_DIM), jnp.zeros(self.carry_dim))
        return self.net.init(key, jnp.zeros(PRIVILEGED_DIM))

    def apply(self, params, obs, stats: RunningStats, carry):
        if self.visual:
            return self.net.apply(params, obs["mask"], obs["lowdim"], carry)
        mu, log_std = self.net.apply(params, stats.normalize(obs["privileged"]))
        return mu, log_std, carry

    def apply_features(self, params, lowdim, carry, features):
        """The visual actor from its encoder's output ``features`` (``encode_masks``) instead of masks:
        (μ, log σ, carry); one step or a batch."""
        return self.net.apply(params, None, lowdim, carry, features=features)


def networks(cfg: QPGConfig):
    return ActorSpec(cfg), Critic(cfg.net.hidden, cfg.net.layer_norm)


@dataclasses.dataclass(frozen=True)
class Policy:
    """A deterministic policy for one world: ``apply(params, obs_dict, carry) -> (action (4,), carry)``;
    ``carry_dim`` is the size of its recurrent state (0 for the expert; episodes start from a zero carry).

    ``apply`` is a pure function cached per configuration and ``params`` its weights, so evaluating new
    weights of the same architecture reuses the compiled evaluation (see ``evaluate``)."""

    apply: object
    params: object = None
    carry_dim: int = 0

    def step(self, obs, carry):
        return self.apply(self.params, obs, carry)


def as_policy(policy) -> Policy:
    """Accept a Policy or a plain function of the privileged observation (29,) -> action (4,)."""
    if isinstance(policy, Policy):
        return policy
    return Policy(lambda params, obs, carry: (policy(obs["privileged"]), carry), None, 0)


@functools.lru_cache(maxsize=16)
def _policy_apply(cfg: QPGConfig):
    actor, _ = networks(cfg)

    def apply(params, obs, carry):
        actor_params, obs_stats = params
        mu, _, carry = actor.apply(actor_params, obs, obs_stats, carry)
        return jnp.tanh(mu), carry

    return apply, actor.carry_dim


def make_policy(cfg: QPGConfig, actor_params, obs_stats: RunningStats) -> Policy:
    """Deterministic (ε = 0) policy of a trained actor, expert or visual."""
    apply, carry_dim = _policy_apply(cfg)
    return Policy(apply, (actor_params, obs_stats), carry_dim)


def load_policy(ckpt_dir: str):
    """(config, actor_params, obs_stats, critic_params, target_params) from a checkpoint directory."""
    cfg = load_config(ckpt_dir)
    path = os.path.join(ckpt_dir, "policy.msgpack")
    if not os.path.exists(path):
        raise FileNotFoundError(f"no policy.msgpack in {ckpt_dir!r}")
    actor, critic = networks(cfg)
    cp = critic.init(jax.random.PRNGKey(0), jnp.zeros((PRIVILEGED_DIM,)))
    template = dict(
        actor_params=actor.init(jax.random.PRNGKey(0)),
        critic_params=cp,
        target_params=cp,
        obs_stats=RunningStats.create(PRIVILEGED_DIM),
        iteration=jnp.zeros((), jnp.int32),
    )
    with open(path, "rb") as f:
        data = f.read()
    try:
        p = flax.serialization.from_bytes(template, data)
    except Exception as e:  # msgpack's and flax's errors for truncated or foreign bytes have no common base
        raise ValueError(f"{path} is corrupt or holds other networks than its config.json ({type(e).__name__})") from e
    return cfg, p["actor_params"], p["obs_stats"], p["critic_params"], p["target_params"]
