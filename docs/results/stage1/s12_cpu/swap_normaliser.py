"""Evaluate actor A and actor B each with its own and with the other's observation normaliser (256 pure-JAX
episodes of the train suite).

    python docs/results/stage1/s12_cpu/swap_normaliser.py RUN_A RUN_B
"""

import dataclasses
import sys

import jax
import numpy as np

from mjx_gap.algos.qpg import train as T
from mjx_gap.env import full_distribution

ca, pa, sa, *_ = T.load_policy(sys.argv[1])
_, pb, sb, *_ = T.load_policy(sys.argv[2])
std_a = np.maximum(np.sqrt(np.asarray(sa.var)), 0.1)  # the normaliser's floor on std
print("mean shift in A's normalised units:", np.round(np.abs(np.asarray(sb.mean) - np.asarray(sa.mean)) / std_a, 3))
env = full_distribution(dataclasses.replace(ca.env, physics="jax"))
for name, p, s in (("A+A", pa, sa), ("B+B", pb, sb), ("A+B", pa, sb), ("B+A", pb, sa)):
    r = T.evaluate(env, T.make_policy(ca, p, s), jax.random.PRNGKey(5), 256, batch=256)
    print(f"actor {name[0]} with normaliser {name[2]}: success {r['success']:.3f} collision {r['collision']:.3f}")
