import dataclasses
import sys
import time

import jax
import numpy as np

from mjx_gap.algos.bc import demos as dm
from mjx_gap.algos.bc import tracking
from mjx_gap.algos.bc.train import BCConfig, fit, save_run
from mjx_gap.env import full_distribution
from mjx_gap.rundir import load_config

env_cfg = dataclasses.replace(full_distribution(load_config("pretrained/expert").env), physics="jax")
cfg = tracking.TrackingConfig()
R, SIG, ROUNDS, OUT = int(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
T0 = time.time()
gs, sts, gos, trs = [], [], [], []
for f, seed in (("runs/s9/yaw_101.npz", 101), ("runs/s9/yaw_102.npz", 102), ("runs/cpu/demos48_yaw_tail.npz", 7)):
    d = dict(np.load(f))
    g, st, go = dm.problems_of(env_cfg, d, jax.random.PRNGKey(seed))
    tr = dm.trackers_of(cfg, env_cfg, d, g, st, go, 200)
    keep = np.flatnonzero(d["feasible"])
    take = lambda t, keep=keep: jax.tree.map(lambda x: x[keep], t)
    gs.append(take(g))
    sts.append(take(st))
    gos.append(go[keep])
    trs.append(take(tr))
cat = lambda xs: jax.tree.map(lambda *a: np.concatenate(a), *xs)
g, st, go, tr = cat(gs), cat(sts), cat(gos), cat(trs)
n = go.shape[0]
print(f"{n} teachers, {time.time() - T0:.0f}s", flush=True)
data = [dm.fly_tracked(env_cfg, tr, g, st, go, jax.random.PRNGKey(1), R, SIG)]
print(
    f"DART: {data[0]['obs'].shape[0]} flights, teacher success {data[0]['success'].mean():.3f}, {time.time() - T0:.0f}s",
    flush=True,
)
for r in range(ROUNDS + 1):
    demos = dm.merge(data)
    bcfg = BCConfig(hidden=(256, 256, 256), seed=r, updates=3000)
    out = fit(bcfg, demos, log=lambda s: None)
    run = f"{OUT}_{r}"
    save_run(run, bcfg, *out, summary=dict(rounds=r, flights=int(demos["obs"].shape[0])))
    h = out[-1][-1]
    own = dm.fly_tracked(env_cfg, tr, g, st, go, jax.random.PRNGKey(100 + r), 1, 0.0, policy=run)
    print(
        f"round {r}: fit train {h['train_loss']:.4f} val {h['val_loss']:.4f}; clone on the plans' starts: success "
        f"{own['success'].mean():.3f} clean {own['clean'].mean():.3f} collision {own['collision'].mean():.3f}; "
        f"{time.time() - T0:.0f}s",
        flush=True,
    )
    if r < ROUNDS:
        data.append(dm.fly_tracked(env_cfg, tr, g, st, go, jax.random.PRNGKey(200 + r), R // 2, 0.05, policy=run))
