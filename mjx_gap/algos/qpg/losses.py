"""Pure loss pieces of QPG, unit-tested against plain loops and hand-worked values."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def actor_objective(rewards, done, next_values, gamma: float):
    """SHAC's short-horizon objective (to be maximised; the loss is its negative).

    rewards, done, next_values: (h, E). ``next_values[k]`` is the value bootstrapped after step k where
    the episode ends there (0 after a termination, the critic after a truncation) and, at k = h-1, for
    every world (the terminal adjoint). Inside a world's horizon the discount restarts after a reset.
    Returns (E,) Σ_k γ^{k-k_s} R_k + γ^{k-k_s+1} V at each episode end / the horizon end, where k_s is
    the step the current segment started.
    """
    h = rewards.shape[0]
    last = jnp.arange(h) == h - 1

    def body(carry, xs):
        acc, disc, total = carry
        r, d, v, is_last = xs
        acc = acc + disc * r
        end = d | is_last
        total = total + jnp.where(end, acc + gamma * disc * v, 0.0)
        acc = jnp.where(end, 0.0, acc)
        disc = jnp.where(d, 1.0, disc * gamma)
        return (acc, disc, total), None

    e = rewards.shape[1:]
    init = (jnp.zeros(e), jnp.ones(e), jnp.zeros(e))
    (_, _, total), _ = jax.lax.scan(body, init, (rewards, done, next_values, last))
    return total


def td_lambda(rewards, done, next_values, gamma: float, lam: float):
    """TD-λ targets by the reverse recursion (SHAC's, with the horizon end treated as an episode end).

    rewards, done, next_values: (h, E) as in ``actor_objective``. Returns (h, E) targets
    G_k = r_k + γ [ (1 - λ') v_k + λ' G_{k+1} ], λ' = λ (1 - d_k), G_h unused.
    """
    h = rewards.shape[0]
    last = jnp.arange(h) == h - 1

    def body(g_next, xs):
        r, d, v, is_last = xs
        cont = lam * (1.0 - (d | is_last).astype(r.dtype))
        g = r + gamma * ((1.0 - cont) * v + cont * g_next)
        return g, g

    _, targets = jax.lax.scan(body, jnp.zeros(rewards.shape[1:]), (rewards, done, next_values, last), reverse=True)
    return targets
