"""Gradient diagnostics of a QPG checkpoint (SPEC §10): does the gradient QPG follows point where returns improve?

    python -m mjx_gap.tools.gradcheck --checkpoint DIR [--envs 256] [--warmup 100] [--states 64] [--json PATH]

1. Actor: the h-step objective J(θ) (SHAC's loss, negated) at a fixed noise draw, its gradient g, and for step
   sizes α the predicted change α·‖g‖ against the realised J(θ + α·g/‖g‖) − J(θ): the ratio is 1 where the
   gradient is a good local model, and falls where the objective is rough on the scale of a step.
2. Critic: at states from the policy's own flights, the target critic's state gradient along random directions of
   position and velocity, ∇_x V · d, against the Monte-Carlo directional derivative of the return from those
   states, (G(x + εd) − G(x − εd)) / 2ε, with G the deterministic policy's discounted return over ``--mc-steps``
   control steps plus the bootstrapped value: their correlation over states (SPEC §10 asks for it).

Both run with the pure-JAX full model, in the trainer's scaled reward units.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

import jax
import jax.numpy as jnp
import numpy as np

from mjx_gap.algos.qpg.train import TrainState, trainer_parts
from mjx_gap.env import GapEnv, VecEnv, full_distribution, step_frozen
from mjx_gap.networks import Critic
from mjx_gap.policy import load_policy, make_policy


def _fly(env: GapEnv, policy, state, steps: int):
    """``steps`` deterministic control steps of a batch without resets."""

    def body(s, _):
        a, _ = jax.vmap(policy.step)(s.obs, jnp.zeros((_worlds(s), 0)))
        return step_frozen(env, s, a), None

    return jax.lax.scan(body, state, None, length=steps)[0]


def _worlds(state) -> int:
    return state.step.shape[0]


def actor_check(cfg, ts: TrainState, key, alphas=(1e-4, 3e-4, 1e-3, 3e-3, 1e-2)) -> dict:
    """Predicted against realised change of the h-step objective along the normalised gradient."""
    parts = trainer_parts(cfg)
    eps = jax.random.normal(key, (cfg.horizon, cfg.num_envs, 4))
    objective = jax.jit(lambda p: -parts["rollout_loss"](p, ts, eps)[0])
    j0, g = jax.jit(jax.value_and_grad(lambda p: -parts["rollout_loss"](p, ts, eps)[0]))(ts.actor_params)
    norm = float(jnp.sqrt(sum(jnp.sum(x * x) for x in jax.tree.leaves(g))))
    rows = []
    for a in alphas:
        p = jax.tree.map(lambda w, d, a=a: w + a * d / max(norm, 1e-12), ts.actor_params, g)
        realised = float(objective(p)) - float(j0)
        rows.append(dict(alpha=a, predicted=a * norm, realised=realised, ratio=realised / (a * norm)))
    return dict(objective=float(j0), grad_norm=norm, steps=rows)


def critic_check(cfg, policy, target_params, stats, state, key, mc_steps: int, eps: float = 0.02) -> dict:
    """Correlation over the batch ``state`` of ∇_x V · d with the Monte-Carlo directional derivative of the return."""
    env = GapEnv(cfg.env)
    critic = Critic(cfg.net.hidden, cfg.net.layer_norm)
    n = _worlds(state)
    d = jax.random.normal(key, (n, 6))
    d = d / jnp.linalg.norm(d, axis=-1, keepdims=True)

    def perturb(s, scale):
        q = s.quad
        return s.replace(quad=q.replace(pos=q.pos + scale * d[:, :3], vel=q.vel + scale * d[:, 3:]))

    def value(s):  # (E,) target critic at the observation of s, differentiable in its pose and velocity
        obs = jax.vmap(lambda w: env.observe(w, jax.random.PRNGKey(0))["privileged"])(s)
        return critic.apply(target_params, stats.normalize(obs))

    predicted = jax.jit(lambda: jax.jvp(lambda t: value(perturb(state, t)), (0.0,), (1.0,))[1])()

    def ret(s):  # (E,) discounted scaled return over mc_steps, plus the bootstrapped value where still flying
        s = s.replace(obs=jax.vmap(lambda w: env.observe(w, jax.random.PRNGKey(0)))(s))

        def body(carry, k):
            s, total = carry
            a, _ = jax.vmap(policy.step)(s.obs, jnp.zeros((n, 0)))
            nxt = step_frozen(env, s, a)
            live = ~s.done
            total = total + jnp.where(live, cfg.gamma**k * nxt.reward * cfg.reward_scale, 0.0)
            return (nxt, total), None

        (s, total), _ = jax.lax.scan(body, (s, jnp.zeros(n)), jnp.arange(mc_steps))
        return total + jnp.where(s.terminated, 0.0, cfg.gamma**mc_steps * value(s))

    ret = jax.jit(ret)
    mc = (ret(perturb(state, eps)) - ret(perturb(state, -eps))) / (2 * eps)
    p, m = np.asarray(predicted, np.float64), np.asarray(mc, np.float64)
    ok = np.isfinite(p) & np.isfinite(m) & ~np.asarray(state.done)  # worlds still flying after the warm-up
    corr = float(np.corrcoef(p[ok], m[ok])[0, 1]) if ok.sum() > 2 and p[ok].std() > 0 and m[ok].std() > 0 else 0.0
    return dict(
        states=int(ok.sum()),
        correlation=corr,
        predicted_rms=float(np.sqrt(np.mean(p[ok] ** 2))),
        mc_rms=float(np.sqrt(np.mean(m[ok] ** 2))),
    )


def diagnose(
    ckpt: str,
    envs: int = 256,
    warmup: int = 100,
    states: int = 64,
    mc_steps: int = 100,
    seed: int = 0,
    obs_gradient: bool | None = None,
    grad_model: str | None = None,
):
    """Both checks on a checkpoint; returns a dict (see the module docstring). ``obs_gradient`` and ``grad_model``
    override the checkpoint's (the actor's gradient through the closed loop, through the full model), to tell which
    of QPG's approximations separates its predicted change from the realised one."""
    cfg, actor_params, stats, critic_params, target_params = load_policy(ckpt)
    env_cfg = dataclasses.replace(
        full_distribution(cfg.env), physics="jax", grad_model=grad_model or cfg.env.grad_model
    )
    obs_gradient = cfg.obs_gradient if obs_gradient is None else obs_gradient
    cfg = dataclasses.replace(cfg, env=env_cfg, num_envs=envs, critic_minibatches=1, obs_gradient=obs_gradient)
    if cfg.net.actor != "mlp":
        raise ValueError("gradcheck takes a privileged (mlp) expert checkpoint")
    k_reset, k_actor, k_dir = jax.random.split(jax.random.PRNGKey(seed), 3)
    env = GapEnv(env_cfg)
    policy = make_policy(cfg, actor_params, stats)
    state = VecEnv(env, envs).reset(k_reset)
    state = jax.jit(lambda s: _fly(env, policy, s, warmup))(state)
    init = jax.jit(trainer_parts(cfg)["init"])(k_reset)
    ts = init.replace(
        actor_params=actor_params,
        critic_params=critic_params,
        target_params=target_params,
        obs_stats=stats,
        env_state=state,
        iteration=jnp.int32(10**6),
    )
    sub = jax.tree.map(lambda x: x[:states], state)
    return dict(
        checkpoint=ckpt,
        envs=envs,
        warmup_steps=warmup,
        obs_gradient=cfg.obs_gradient,
        grad_model=env_cfg.grad_model,
        actor=actor_check(cfg, ts, k_actor),
        critic=critic_check(cfg, policy, target_params, stats, sub, k_dir, mc_steps),
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--envs", type=int, default=256, help="worlds of the actor check")
    ap.add_argument("--warmup", type=int, default=100, help="control steps flown before the checks")
    ap.add_argument("--states", type=int, default=64, help="states of the critic check (<= envs)")
    ap.add_argument("--mc-steps", type=int, default=100, help="control steps of each Monte-Carlo return")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--obs-gradient",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="the actor's gradient through its observations too (default: the checkpoint's, QPG: off)",
    )
    ap.add_argument(
        "--grad-model",
        choices=("surrogate", "full"),
        default=None,
        help="the model the gradient goes through (default: the checkpoint's)",
    )
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    for name in ("envs", "states", "mc_steps"):
        if getattr(a, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be positive")
    if a.states > a.envs:
        ap.error("--states must not exceed --envs")
    try:
        res = diagnose(a.checkpoint, a.envs, a.warmup, a.states, a.mc_steps, a.seed, a.obs_gradient, a.grad_model)
    except (FileNotFoundError, ValueError) as e:
        ap.error(str(e))
    act, cr = res["actor"], res["critic"]
    print(
        f"actor (obs_gradient={res['obs_gradient']}, grad_model={res['grad_model']}): objective "
        f"{act['objective']:.4f}, |g| {act['grad_norm']:.4g}"
    )
    for r in act["steps"]:
        print(
            f"  alpha {r['alpha']:.0e}: predicted {r['predicted']:+.4g} realised {r['realised']:+.4g} "
            f"ratio {r['ratio']:+.3f}"
        )
    print(
        f"critic: corr(grad V . d, Monte-Carlo dG/dd) = {cr['correlation']:+.3f} over {cr['states']} states "
        f"(rms {cr['predicted_rms']:.3g} vs {cr['mc_rms']:.3g})"
    )
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
