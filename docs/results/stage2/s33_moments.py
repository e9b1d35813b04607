"""Give a trained CNN + GRU visual actor the mask's image moments (``visual_moments``, DEVIATIONS 24) as extra GRU
inputs, leaving the function it computes unchanged: every weight is copied, and the GRU's input weights get zero
rows for the 14 moments of each camera view, which ``MaskEncoder`` appends after its 32 features (before the 12
low-dimensional values). A DAgger or QPG run from the result (``--set init_from=OUT --set visual_moments=true``) then
starts at the actor's own success and can learn to read the moments.

    python docs/results/stage2/s33_moments.py RUN OUT      # e.g. runs/s32/dagger runs/s33/dagger_moments

Checks, before writing: the widened actor's actions and recurrent states equal the original's, over 64 steps of
random masks and low-dimensional values (the moments then differ from zero), to float32 rounding.
"""

import dataclasses
import sys

import jax
import jax.numpy as jnp
import numpy as np

from mjx_gap.algos.qpg.train import LOWDIM_DIM
from mjx_gap.policy import ActorSpec, load_policy
from mjx_gap.render import mask_moments
from mjx_gap.rundir import save_policy_run


def widen(cfg, actor_params):
    """(cfg with visual_moments, actor params with zero input rows for the moments) from a visual actor's."""
    if cfg.actor != "visual" or cfg.visual_moments:
        raise ValueError("expects a visual actor without visual_moments")
    if cfg.visual_features <= 0:
        raise ValueError("expects visual_features > 0 (the moments follow the projected features)")
    new_cfg = dataclasses.replace(cfg, visual_moments=True)
    template = ActorSpec(new_cfg).init(jax.random.PRNGKey(0))
    n_mom = int(mask_moments(jnp.zeros(cfg.env.rig.shape, bool)).shape[-1])
    f = cfg.visual_features

    def copy(path, new, old):
        if new.shape == old.shape:
            return old
        name = jax.tree_util.keystr(path)
        if "GRUCell" not in name or new.shape != (old.shape[0] + n_mom,) + old.shape[1:]:
            raise ValueError(f"unexpected shape change at {name}: {old.shape} -> {new.shape}")
        return jnp.concatenate([old[:f], jnp.zeros((n_mom,) + old.shape[1:], old.dtype), old[f:]], 0)

    return new_cfg, jax.tree_util.tree_map_with_path(copy, template, actor_params)


def check_same_function(cfg, params, new_cfg, new_params, steps: int = 64, seed: int = 0):
    """Max |difference| of actions and recurrent states of the two actors over ``steps`` random inputs."""
    a, b = ActorSpec(cfg), ActorSpec(new_cfg)
    key = jax.random.PRNGKey(seed)
    ca = cb = jnp.zeros(a.carry_dim)
    worst = 0.0
    for _ in range(steps):
        key, k1, k2 = jax.random.split(key, 3)
        obs = dict(mask=jax.random.uniform(k1, a.mask_shape) < 0.02, lowdim=jax.random.normal(k2, (LOWDIM_DIM,)))
        mu_a, _, ca = a.apply(params, obs, None, ca)
        mu_b, _, cb = b.apply(new_params, obs, None, cb)
        worst = max(worst, float(jnp.abs(mu_a - mu_b).max()), float(jnp.abs(ca - cb).max()))
    return worst


def main(run: str, out: str):
    cfg, actor, stats, critic, target = load_policy(run)
    new_cfg, new_actor = widen(cfg, actor)
    err = check_same_function(cfg, actor, new_cfg, new_actor)
    if not np.isfinite(err) or err > 1e-5:
        sys.exit(f"the widened actor differs from {run}'s by {err:.3g}; nothing written")
    save_policy_run(out, new_cfg, new_actor, stats, critic, target, dict(widened=dict(source=run, max_diff=err)))
    print(f"{run} -> {out}: visual_moments on, same function (max difference {err:.2g} over 64 random steps)")


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    main(*sys.argv[1:])
