"""Does QPG's gradient improve the objective it is the gradient of? A probe of the committed clone.

The twelfth and fifteenth sessions saw every QPG fine-tune of `pretrained/expert_track` lose its success within
30-100 iterations, whatever the step size, and read that the short-horizon objective's gradient points away from
success. This script separates the two readings that leaves open:

- (a) the gradient is wrong for the realised objective: the loss QPG reports (its rollouts flown with the full
  model, collisions and their penalties included) does not fall along the gradient, because the gradient is taken
  through the smooth surrogate, which sees no contact;
- (b) the gradient is right for that objective, and the objective itself is not the task's: the loss falls while
  the success of whole episodes falls too.

From the clone (its own critic, the fifteenth session's fine-tune `ft_vg` otherwise: value gradient at full weight,
512 worlds, the training curriculum's starts, pure-JAX physics), after ``--spread`` horizons flown to spread the
worlds over the clone's own flights, one QPG actor gradient g is taken on a batch of rollouts; then for steps
θ − α d (d = g/|g|, or sign(g)/√n with ``--direction sign``) the script reports, on the same worlds and the same
exploration noise (common random numbers), the realised h-step loss (and its reward and terminal-value parts), on
fresh batches too, and the deterministic policy's success over ``--episodes`` whole episodes of SPEC's train suite
(pure JAX, the same episodes for every α). The linear prediction of the loss, L(0) − α g·d, is written beside it.

    python docs/results/stage1/s33_cpu/step_probe.py [--alphas ...] [--episodes 256] [--out step_probe.json]
"""

import argparse
import dataclasses
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from mjx_gap.algos.qpg.losses import actor_objective
from mjx_gap.algos.qpg.train import PRESETS, init_from_run, trainer_parts
from mjx_gap.env import full_distribution
from mjx_gap.evaluation import evaluate
from mjx_gap.policy import make_policy


def probe_config(num_envs: int, horizon: int, grad_model: str = "surrogate", from_reset: bool = False):
    base = PRESETS["gpu_continue"]
    env = dataclasses.replace(base.env, physics="jax", grad_model=grad_model)
    if from_reset:  # SPEC's starts alone, every world at its episode's first step
        env = dataclasses.replace(env, start_near_gate=0.0, start_past_gate=0.0)
    return dataclasses.replace(
        base,
        env=env,
        desync=not from_reset,
        hidden=(512, 512, 512),
        roll_start_deg=90.0,
        value_grad_warmup=0,
        value_grad_ramp=1,
        actor_lr=1e-5,
        update_normaliser=False,
        num_envs=num_envs,
        horizon=horizon,
        seed=71,
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--checkpoint", default="pretrained/expert_track")
    ap.add_argument("--num-envs", type=int, default=512)
    ap.add_argument("--horizon", type=int, default=32)
    ap.add_argument("--spread", type=int, default=8, help="horizons flown before the probe (on-policy states)")
    ap.add_argument("--fresh", type=int, default=3, help="further batches (other worlds and noise) to score L on")
    ap.add_argument("--alphas", type=float, nargs="+", default=[-0.1, -0.03, -0.01, 0.0, 0.01, 0.03, 0.1, 0.3])
    ap.add_argument("--episodes", type=int, default=256)
    ap.add_argument(
        "--grad-model",
        choices=("surrogate", "full"),
        default="surrogate",
        help="the model QPG's gradient goes through (env.grad_model; the rollouts fly the full model)",
    )
    ap.add_argument(
        "--direction",
        choices=("grad", "sign", "random"),
        default="grad",
        help="the unit step: g / |g|, sign(g) / sqrt(n) (what Adam's first steps take), or a random one (control)",
    )
    ap.add_argument(
        "--from-reset",
        action="store_true",
        help="every batch from fresh resets of SPEC's starts (no desync, no near- or past-gate starts; --spread 0): "
        "the h-step window covers each episode's approach and crossing",
    )
    ap.add_argument("--out", default="step_probe.json")
    a = ap.parse_args()
    if a.from_reset and a.spread:
        raise SystemExit("--from-reset flies its batches from fresh resets: give --spread 0")

    cfg = probe_config(a.num_envs, a.horizon, a.grad_model, a.from_reset)
    parts = trainer_parts(cfg)
    ts = parts["init"](jax.random.PRNGKey(cfg.seed))
    ts = init_from_run(ts, a.checkpoint)
    h, e = cfg.horizon, cfg.num_envs

    def losses(params, ts, eps):
        """(loss, reward part, value part, collisions, successes) of one rollout, as QPG computes it."""
        loss, (_, traj) = parts["rollout_loss"](params, ts, eps)
        r_only = -jnp.mean(actor_objective(traj["r"], traj["done"], jnp.zeros_like(traj["v"]), cfg.gamma)) / h
        return jnp.stack([loss, r_only, loss - r_only, traj["collision"].sum(), traj["success"].sum()])

    losses = jax.jit(losses)
    advance = jax.jit(lambda p, ts, eps: parts["rollout_loss"](p, ts, eps)[1][0])
    grad = jax.jit(jax.grad(lambda p, ts, eps: parts["rollout_loss"](p, ts, eps)[0]))
    grad_r = jax.jit(jax.grad(lambda p, ts, eps: losses(p, ts, eps)[1]))  # of the reward part alone

    key = jax.random.PRNGKey(1)
    t0 = time.time()
    batches = []
    for b in range(1 + a.fresh):
        if a.from_reset:  # other worlds for every batch
            ts = init_from_run(parts["init"](jax.random.PRNGKey(cfg.seed + 1000 * b)), a.checkpoint)
        for _s in range(a.spread):
            key, k = jax.random.split(key)
            env_state, carry = advance(ts.actor_params, ts, jax.random.normal(k, (h, e, 4)))
            ts = ts.replace(env_state=env_state, actor_carry=carry)
        key, k = jax.random.split(key)
        batches.append((ts, jax.random.normal(k, (h, e, 4))))
    print(f"spread the worlds over {a.spread} horizons x {1 + a.fresh} batches: {time.time() - t0:.0f} s", flush=True)

    ts0, eps0 = batches[0]
    g = grad(ts0.actor_params, ts0, eps0)
    gnorm = float(jnp.sqrt(sum(jnp.sum(x**2) for x in jax.tree.leaves(g))))
    n_par = sum(x.size for x in jax.tree.leaves(g))
    print(f"|g| = {gnorm:.4g} over {n_par} weights (RMS per weight {gnorm / np.sqrt(n_par):.3g})", flush=True)

    if a.direction == "sign":  # Adam's first steps: every weight by the same amount, against its gradient's sign
        d = jax.tree.map(lambda x: jnp.sign(x) / np.sqrt(n_par), g)
    elif a.direction == "random":  # the control: a random unit direction (the gradient's slope along it ~ |g|/sqrt(n))
        leaves, tdef = jax.tree.flatten(g)
        keys = jax.random.split(jax.random.PRNGKey(7), len(leaves))
        z = [jax.random.normal(k, x.shape) for k, x in zip(keys, leaves)]
        zn = float(jnp.sqrt(sum(jnp.sum(x**2) for x in z)))
        d = jax.tree.unflatten(tdef, [x / zn for x in z])
    else:
        d = jax.tree.map(lambda x: x / gnorm, g)
    dot = lambda u, v: float(sum(jnp.sum(x * y) for x, y in zip(jax.tree.leaves(u), jax.tree.leaves(v))))  # noqa: E731
    slope, slope_r = dot(g, d), dot(grad_r(ts0.actor_params, ts0, eps0), d)
    print(
        f"direction {a.direction}: the gradient's slope of the loss along it {-slope:+.4g} per unit step "
        f"(reward part {-slope_r:+.4g}, terminal-value part {slope_r - slope:+.4g})",
        flush=True,
    )
    env = full_distribution(cfg.env)

    rows = []
    for alpha in a.alphas:
        p = jax.tree.map(lambda x, dx, s=alpha: x - s * dx, ts0.actor_params, d)
        same = np.asarray(losses(p, ts0, eps0))
        fresh = np.mean([np.asarray(losses(p, t, k)) for t, k in batches[1:]], 0) if a.fresh else same * np.nan
        ev = evaluate(env, make_policy(cfg, p, ts0.obs_stats), jax.random.PRNGKey(0), a.episodes, batch=a.episodes)
        row = dict(
            alpha=alpha,
            loss=float(same[0]),
            loss_linear=None,
            reward_part=float(same[1]),
            value_part=float(same[2]),
            collisions=int(same[3]),
            successes=int(same[4]),
            fresh_loss=float(fresh[0]),
            fresh_reward_part=float(fresh[1]),
            fresh_value_part=float(fresh[2]),
            success=ev["success"],
            collision=ev["collision"],
            traversed=ev["traversed"],
            stalled=ev["stalled"],
            episode_return=ev["mean_return"],
        )
        rows.append(row)
        print(
            f"alpha {alpha:+.3f}: L {same[0]:+.5f} (R {same[1]:+.5f} V {same[2]:+.5f}; {int(same[3])} collisions, "
            f"{int(same[4])} successes in the batch) | fresh L {fresh[0]:+.5f} | success {ev['success']:.3f} "
            f"collision {ev['collision']:.3f} return {ev['mean_return']:+.1f} ({a.episodes} episodes)  [{time.time() - t0:.0f} s]",
            flush=True,
        )
    l0 = float(losses(ts0.actor_params, ts0, eps0)[0])  # the clone's own loss, whatever --alphas holds
    for r in rows:
        r["loss_linear"] = l0 - r["alpha"] * slope
    with open(a.out, "w") as f:
        json.dump(
            dict(
                checkpoint=a.checkpoint,
                grad_norm=gnorm,
                weights=n_par,
                slope=slope,
                slope_reward=slope_r,
                args=vars(a),
                rows=rows,
            ),
            f,
            indent=1,
        )
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
