"""The clone under a random sign perturbation of each weight (1e-4, 5e-4, 2e-3), and moved along the step a QPG
fine-tune took from it (fractions 0.25, 0.5, 1), each over 256 pure-JAX episodes of the train suite, with the
clone's normaliser.

    python docs/results/stage1/s12_cpu/perturb.py CLONE_RUN FINE_TUNED_RUN
"""

import dataclasses
import sys

import jax
import jax.numpy as jnp

from mjx_gap.algos.qpg import train as T
from mjx_gap.env import full_distribution

cfg, ap, st, *_ = T.load_policy(sys.argv[1])
fp = T.load_policy(sys.argv[2])[1]
env = full_distribution(dataclasses.replace(cfg.env, physics="jax"))


def ev(params, tag):
    r = T.evaluate(env, T.make_policy(cfg, params, st), jax.random.PRNGKey(5), 256, batch=256)
    print(f"{tag}: success {r['success']:.3f} collision {r['collision']:.3f}", flush=True)


leaves, tree = jax.tree.flatten(ap)
for eps in (1e-4, 5e-4, 2e-3):
    keys = jax.random.split(jax.random.PRNGKey(1), len(leaves))
    pert = [x + eps * jnp.sign(jax.random.normal(k, x.shape)) for x, k in zip(leaves, keys)]
    ev(jax.tree.unflatten(tree, pert), f"random sign perturbation {eps:g} per weight")
print(
    "fine-tuned max |dw| per leaf", [round(float(jnp.abs(a - b).max()), 5) for a, b in zip(leaves, jax.tree.leaves(fp))]
)
for frac in (0.25, 0.5, 1.0):
    ev(jax.tree.map(lambda x, y, f=frac: x + f * (y - x), ap, fp), f"clone + {frac} x (fine-tuned - clone)")
