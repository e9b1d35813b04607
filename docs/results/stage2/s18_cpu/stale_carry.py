"""Is the student's held-out gap over-fitting or stale recurrent states? (eighteenth session)

    python docs/results/stage2/s18_cpu/stale_carry.py RUN N

Flies the first N episodes of RUN's round 0 again under the round's key (the teacher alone: the same states and
labels as the fit saw) twice: with the freshly initialised student, which reproduces the recorded flights exactly
(their recurrent states at each window's start are that untrained student's), and with the trained student (its own
recurrent states). Prints the trained student's mean window loss on each: the same steps, two different starting
states for the windows.
"""

import dataclasses
import json
import sys

import jax
import numpy as np
from mjx_gap.algos.distill import train as dt

from mjx_gap.policy import ActorSpec, load_policy

run, n = sys.argv[1], int(sys.argv[2])
saved = json.load(open(f"{run}/distill.json"))["config"]
cfg = dt.DistillConfig(
    **{k: v for k, v in saved.items() if k in {f.name for f in dataclasses.fields(dt.DistillConfig)}}
)
scfg, s_actor, *_ = load_policy(run)
tcfg, t_actor, t_stats, *_ = load_policy(cfg.teacher)
spec, rig = ActorSpec(scfg), scfg.env.rig
key = jax.random.PRNGKey(cfg.seed)
init = spec.init(jax.random.fold_in(key, 0))  # the student the round-0 flights were recorded with
fly = dt._collector(scfg, tcfg, dt.flight_env(cfg, scfg), n, cfg.window, cfg.noise)
loss = jax.jit(lambda b: dt.window_loss(spec, rig, s_actor, b))
k0 = jax.random.fold_in(key, 1000)  # round 0, chunk 0 (the first ``chunk`` episodes; N <= chunk)
for name, student in (("recorded (untrained student's states)", init), ("trained student's own states", s_actor)):
    rec, gates, ok = fly((t_actor, t_stats), student, k0, 1.0)
    l = dt.mean_window_loss(loss, rec, gates, cfg.window, 16)
    first = dict(rec, valid=rec["valid"].at[:, cfg.window :].set(False))  # windows that start at step 0 only
    l0 = dt.mean_window_loss(loss, first, gates, cfg.window, 16)
    print(
        f"{name}: loss {l:.4f} over {int(np.asarray(rec['valid']).sum())} steps; first windows only {l0:.4f}; "
        f"teacher success {float(ok.mean()):.3f}",
        flush=True,
    )
