"""PPO pieces: generalised advantage estimation and the clipped surrogate loss (pure, tested)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

LOG_2PI = jnp.log(2.0 * jnp.pi)


def gae(rewards, values, next_values, done, gamma: float, lam: float):
    """Advantages (h, E) by the reverse recursion A_k = δ_k + γλ(1 - d_k) A_{k+1},
    δ_k = r_k + γ v'_k - v_k, where v'_k is the value after step k (0 after a termination, the critic
    after a truncation or at the horizon end). Returns (advantages, returns = advantages + values)."""

    def body(a_next, xs):
        r, v, nv, d = xs
        delta = r + gamma * nv - v
        a = delta + gamma * lam * (1.0 - d.astype(r.dtype)) * a_next
        return a, a

    _, adv = jax.lax.scan(body, jnp.zeros(rewards.shape[1:]), (rewards, values, next_values, done), reverse=True)
    return adv, adv + values


def tanh_gaussian_logprob(pre_tanh, mu, log_std):
    """log π(u) of u = tanh(x), x ~ N(mu, σ²), summed over the last axis (with the tanh Jacobian)."""
    z = (pre_tanh - mu) / jnp.exp(log_std)
    logp = -0.5 * (z**2 + LOG_2PI) - log_std
    # log |d tanh(x)/dx| = 2 (log 2 - x - softplus(-2x)), numerically stable
    jac = 2.0 * (jnp.log(2.0) - pre_tanh - jax.nn.softplus(-2.0 * pre_tanh))
    return jnp.sum(logp - jac, axis=-1)


def ppo_loss(logp_new, logp_old, adv, values, returns, clip: float, vf_coef: float, ent: jax.Array, ent_coef: float):
    """Clipped surrogate + value MSE − entropy bonus (all means over the batch)."""
    ratio = jnp.exp(logp_new - logp_old)
    pg = -jnp.mean(jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - clip, 1 + clip) * adv))
    vf = jnp.mean((values - returns) ** 2)
    return pg + vf_coef * vf - ent_coef * ent, (pg, vf)
