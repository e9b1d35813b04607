"""Evaluation (SPEC §11): full episodes flown by a deterministic policy, batched and compiled once per architecture,
and the metrics the results tables report."""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from mjx_gap import math as qm
from mjx_gap.env import EnvConfig, GapEnv, full_distribution, step_frozen
from mjx_gap.policy import as_policy

SUITES = ("train", "real", "shapes")
"""The named evaluation suites: SPEC's reset distribution, the paper's real-flight rolls, the unseen gap shapes."""
REAL_ROLLS_DEG = (-80.0, -70.0, -60.0, -45.0, 45.0, 60.0, 70.0, 80.0)

ROLL_BINS = (0, 15, 30, 45, 60, 75, 90)


@functools.lru_cache(maxsize=16)
def _eval_runner(env_cfg: EnvConfig, apply, carry_dim: int, batch: int):
    """Jitted ``run(params, key)`` of one batch of full episodes; cached so repeated evaluations during
    training compile once."""
    env = GapEnv(env_cfg)
    steps = env_cfg.episode_steps

    @jax.jit
    def run(params, key):
        n = batch
        s0 = jax.vmap(env.reset)(jax.random.split(key, n))
        step = jax.vmap(lambda o, c: apply(params, o, c))

        def body(carry, _):
            s, final, vmax, ret, hc = carry
            a, hc = step(s.obs, hc)
            nxt = step_frozen(env, s, a)  # finished worlds (s.done) stay as they were
            fin = s.done
            final = jax.tree.map(lambda f, x: jnp.where(nxt.done & ~fin, x, f), final, nxt.metrics)
            vmax = jnp.where(fin, vmax, jnp.maximum(vmax, nxt.metrics["speed"]))
            ret = ret + jnp.where(fin, 0.0, nxt.reward)  # the episode's steps only, its last one included
            return (nxt, final, vmax, ret, hc), nxt.metrics["speed"] * ~fin

        init = (s0, s0.metrics, jnp.zeros(n), jnp.zeros(n), jnp.zeros((n, carry_dim)))
        (s, final, vmax, ret, _), speeds = jax.lax.scan(body, init, None, length=steps)
        roll, _ = jax.vmap(qm.roll_pitch)(s0.gate.quat)
        final = dict(
            final,
            d_goal_end=jnp.linalg.norm(s.quad.pos - s.goal, axis=-1),
            episode_return=ret,
            x_gate_end=jax.vmap(lambda g, p: g.to_gate_frame(p)[0])(s.gate, s.quad.pos),
        )
        return final, vmax, speeds.sum(0) / jnp.maximum((speeds > 0).sum(0), 1), roll

    return run


def evaluate(env_cfg: EnvConfig, policy, key, episodes: int, batch: int = 1024, progress=None) -> dict:
    """Roll out ``episodes`` full episodes with a deterministic policy (a ``Policy``, or a function of the
    privileged observation).

    Returns SPEC §11's metrics: success, clean-traversal, collision rates, speeds, time to pass, and
    success per |gate roll| bin; beside them where the drones end up (stalled, distance to the goal) and the mean
    undiscounted return of the episodes (``mean_return``: SPEC §6's reward summed over each episode's steps)."""
    pol = as_policy(policy)
    batch = min(batch, episodes)
    run = _eval_runner(env_cfg, pol.apply, pol.carry_dim, batch)
    run = functools.partial(run, pol.params)
    outs = []
    for i in range(math.ceil(episodes / batch)):
        key, k = jax.random.split(key)
        outs.append(jax.device_get(run(k)))
        if progress:
            progress(min((i + 1) * batch, episodes), episodes)
    final = {k: np.concatenate([o[0][k] for o in outs])[:episodes] for k in outs[0][0]}
    vmax = np.concatenate([o[1] for o in outs])[:episodes]
    vmean = np.concatenate([o[2] for o in outs])[:episodes]
    signed_roll = np.degrees(np.concatenate([o[3] for o in outs])[:episodes])
    roll = np.abs(signed_roll)
    # gate roll minus drone roll at the first crossing or termination, signed so that > 0 means under-rolled
    under = np.degrees(final["roll_error_at_gate"]) * np.where(signed_roll < 0, -1.0, 1.0)
    passed = final["pass_step"] >= 0
    res = dict(
        episodes=int(episodes),
        success=float(final["success"].mean()),
        clean=float(final["clean"].mean()),
        traversed=float(final["traversed"].mean()),
        collision=float(final["collision"].mean()),
        floor=float(final["crashed_floor"].mean()),
        out_of_bounds=float(final["out_of_bounds"].mean()),
        nonfinite=float(final["nonfinite"].mean()),
        mean_speed=float(vmean.mean()),
        max_speed=float(vmax.max()),
        mean_max_speed=float(vmax.mean()),
        time_to_pass_s=float(final["pass_step"][passed].mean() * env_cfg.dt) if passed.any() else float("nan"),
        # where the drones end up: still in front of the gate at the end, and the final distance to the goal
        stalled=float(
            (
                (final["pass_step"] < 0)
                & (final["x_gate_end"] < 0)
                & ~final["collision"]
                & ~final["crashed_floor"]
                & ~final["out_of_bounds"]
            ).mean()
        ),
        median_d_goal_end=float(np.median(final["d_goal_end"])),
        # crossed the gate plane outside the opening without touching the frame (flew around it)
        missed=float((final["traversed"] & ~final["clean"] & ~final["collision"]).mean()),
        under_roll_deg=_nanmedian(under),
        mean_return=float(final["episode_return"].mean()),
    )
    res.update(roll_tables(roll, final["success"], under))
    return res


def roll_tables(roll_deg, success, under) -> dict:
    """Success and median under-roll per |gate roll| bin (``ROLL_BINS``, [lo, hi), the last one closed), and, where
    the episodes hold at most 8 distinct gate rolls (a fixed-roll suite such as ``real``), success and episode count
    per roll. The rolls, recovered from the gates' quaternions, are rounded to 1e-4° first: a gate set to exactly 45°
    reads 44.99999° or 45.00001°, which would split it between two bins."""
    roll = np.round(np.abs(np.asarray(roll_deg, np.float64)), 4)
    success = np.asarray(success, bool)
    out = {"success_by_roll_deg": {}, "under_roll_by_roll_deg": {}}
    for lo, hi in zip(ROLL_BINS[:-1], ROLL_BINS[1:]):
        sel = (roll >= lo) & ((roll < hi) | ((hi == ROLL_BINS[-1]) & (roll <= hi)))
        out["success_by_roll_deg"][f"{lo}-{hi}"] = float(success[sel].mean()) if sel.any() else float("nan")
        out["under_roll_by_roll_deg"][f"{lo}-{hi}"] = _nanmedian(np.asarray(under)[sel])
    values = np.unique(np.round(roll, 1))
    if values.size <= 8:
        near = np.round(roll, 1)
        out["success_by_gate_roll_deg"] = {f"{v:g}": float(success[near == v].mean()) for v in values}
        out["episodes_by_gate_roll_deg"] = {f"{v:g}": int((near == v).sum()) for v in values}
    return out


def _nanmedian(x) -> float:
    """Median of the finite entries (NaN if none)."""
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    return float(np.median(x)) if x.size else float("nan")


def suite_configs(env_cfg, suite: str):
    """[(name, EnvConfig)] of a named suite, always with the full reset distribution otherwise."""
    full = full_distribution(env_cfg)
    if suite == "train":
        return [("train", full)]
    if suite == "real":
        return [("real", dataclasses.replace(full, gate_roll_values=tuple(math.radians(r) for r in REAL_ROLLS_DEG)))]
    if suite == "shapes":
        return [(s, dataclasses.replace(full, gate_shape=s)) for s in ("ellipse", "trapezoid", "triangle")]
    raise ValueError(f"unknown suite {suite!r}; expected one of {SUITES}")
