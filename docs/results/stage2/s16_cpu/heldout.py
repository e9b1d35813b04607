"""Held-out imitation loss of a distilled student (sixteenth session): python heldout.py RUN N SEED.

Flies N fresh episodes with the teacher alone (beta 1) and N with the student alone (beta 0), from the run's flight
environment with its action noise, under keys no round uses; every step labelled by the teacher; prints each set's
success and the student's mean loss over all their windows (``mean_window_loss``). ``train.distill`` now reports the
first of these every round (``val_episodes``); the second is the loss on the student's own states."""

import dataclasses
import json
import sys

import jax
from mjx_gap.algos.distill import train as dt

from mjx_gap.policy import ActorSpec, load_policy

run, n, seed = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
saved = json.load(open(f"{run}/distill.json"))["config"]  # fields added since the run take their defaults
cfg = dt.DistillConfig(
    **{k: v for k, v in saved.items() if k in {f.name for f in dataclasses.fields(dt.DistillConfig)}}
)
scfg, s_actor, *_ = load_policy(run)
tcfg, t_actor, t_stats, *_ = load_policy(cfg.teacher)
spec, rig = ActorSpec(scfg), scfg.env.rig
fly = dt._collector(scfg, tcfg, dt.flight_env(cfg, scfg), n, cfg.window, cfg.noise)
loss = jax.jit(lambda b: dt.window_loss(spec, rig, s_actor, b))
for beta in (1.0, 0.0):
    rec, gates, ok = fly((t_actor, t_stats), s_actor, jax.random.PRNGKey(10_000 + seed), beta)
    held = dt.mean_window_loss(loss, rec, gates, cfg.window, 16)
    print(
        f"{run}: beta {beta}: {n} flights, success {float(ok.mean()):.3f}, loss {held:.4f} over "
        f"{int(rec['valid'].sum())} steps",
        flush=True,
    )
