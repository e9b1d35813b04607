"""How far one QPG actor update moves the policy: the privileged expert's MLP against the visual CNN + GRU actor.

From the same initial state (random networks, SPEC's reset distribution, pure-JAX physics), one QPG actor gradient
over h steps (no critic: the update a run makes before its value gradient starts) and one Adam step at the
configured learning rate; then the mean change of the deterministic action, tanh μ, along an h-step flight of the
initial policy, each network carrying its own GRU state. Rows:
- ``privileged``: the expert (3 × 256 MLP on the normalised 29-value observation);
- ``visual``: SPEC §10's visual actor, its 12 low-dim values × 10 (SPEC §7);
- ``visual, low-dim x1``: the same with the gain at 1 (a diagnosis of the input scale, not SPEC's).

    python docs/results/stage2/step_size_probe.py --envs 64 --seeds 0 1 2
"""

import argparse

import jax
import jax.numpy as jnp
import numpy as np
import optax

import mjx_gap.env as env_module
from mjx_gap.algos.qpg.train import PRESETS, _optimizers, trainer_parts
from mjx_gap.config import replace
from mjx_gap.env import GapEnv, VecEnv
from mjx_gap.policy import ActorSpec


def probe(cfg, seed: int) -> dict:
    parts = trainer_parts(cfg)
    ts = jax.jit(parts["init"])(jax.random.PRNGKey(seed))
    h, e = cfg.horizon, cfg.num_envs
    eps = jax.random.normal(jax.random.PRNGKey(100 + seed), (h, e, 4))
    (_, _), grads = jax.jit(parts["actor_gradient"])(ts.actor_params, ts, eps)
    actor_opt, _ = _optimizers(cfg)
    upd, _ = actor_opt.update(grads, actor_opt.init(ts.actor_params), ts.actor_params)
    new = optax.apply_updates(ts.actor_params, upd)
    actor, venv = ActorSpec(cfg), VecEnv(GapEnv(cfg.env), e)

    @jax.jit
    def flight(ts):
        def body(c, _):
            s, ha, hb = c
            mu_a, _, ha = actor.apply(ts.actor_params, s.obs, ts.obs_stats, ha)
            mu_b, _, hb = actor.apply(new, s.obs, ts.obs_stats, hb)
            nxt, stepped = venv.step(s, jnp.tanh(mu_a))
            keep = ~stepped.done[:, None]
            return (nxt, ha * keep, hb * keep), jnp.abs(jnp.tanh(mu_b) - jnp.tanh(mu_a))

        zeros = jnp.zeros((e, actor.carry_dim))
        return jax.lax.scan(body, (ts.env_state, zeros, zeros), None, length=h)[1]

    d = np.asarray(flight(ts))  # (h, E, 4)
    return dict(
        thrust=float(d[..., 0].mean()), rates=float(d[..., 1:].mean()), grad_norm=float(optax.global_norm(grads))
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", type=int, default=64)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    a = ap.parse_args(argv)
    base = replace(PRESETS["qpg"], num_envs=a.envs, critic=False)
    visual = replace(base, actor="visual", env=replace(base.env, visual=True))
    rows = [("privileged", base, 10.0), ("visual", visual, 10.0), ("visual, low-dim x1", visual, 1.0)]
    print(f"{'actor':<22}{'seed':>5}{'|Δ thrust|':>12}{'|Δ rates|':>12}{'|grad|':>10}")
    for name, cfg, gain in rows:
        env_module.LOWDIM_GAIN = gain
        try:
            for s in a.seeds:
                r = probe(cfg, s)
                print(f"{name:<22}{s:>5}{r['thrust']:>12.4f}{r['rates']:>12.4f}{r['grad_norm']:>10.3g}", flush=True)
        finally:
            env_module.LOWDIM_GAIN = 10.0


if __name__ == "__main__":
    main()
