import dataclasses
import time

import jax
import numpy as np

from mjx_gap.algos.bc import demos as dm
from mjx_gap.algos.bc import tracking
from mjx_gap.env import full_distribution
from mjx_gap.rundir import load_config

env_cfg = dataclasses.replace(full_distribution(load_config("pretrained/expert").env), physics="jax")
cfg = tracking.TrackingConfig()
for f, seed in (("runs/s9/yaw_101.npz", 101),):
    d = dict(np.load(f))
    t0 = time.time()
    g, st, go = dm.problems_of(env_cfg, d, jax.random.PRNGKey(seed))
    tr = dm.trackers_of(cfg, env_cfg, d, g, st, go, 200)
    print("trackers", time.time() - t0, flush=True)
    feas = d["feasible"]
    for sigma in (0.0, 0.1, 0.2):
        t0 = time.time()
        out = dm.fly_tracked(env_cfg, tr, g, st, go, jax.random.PRNGKey(1), 2, sigma)
        fr = np.repeat(feas, 2)
        print(
            f"sigma {sigma}: success {out['success'][fr].mean():.2f} clean {out['clean'][fr].mean():.2f} "
            f"(infeasible plans: success {out['success'][~fr].mean():.2f}) {time.time() - t0:.0f}s",
            flush=True,
        )
