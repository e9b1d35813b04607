"""Teacher for a new problem from the nearest plan of a library, moved to the new gate's height and yaw."""

import dataclasses
import sys

import jax
import jax.numpy as jnp
import numpy as np

from mjx_gap import math as qm
from mjx_gap.algos.bc import demos as dm
from mjx_gap.algos.bc import tracking as tk
from mjx_gap.env import full_distribution
from mjx_gap.rundir import load_config
from mjx_gap.tools.feasibility import sample_problem_batch

env_cfg = dataclasses.replace(full_distribution(load_config("pretrained/expert").env), physics="jax")
P = env_cfg.params
probs = []
for f, seed in (("runs/s9/yaw_101.npz", 101), ("runs/s9/yaw_102.npz", 102), ("runs/cpu/demos48_yaw_tail.npz", 7)):
    d = dict(np.load(f))
    g, st, go = dm.problems_of(env_cfg, d, jax.random.PRNGKey(seed))
    k = np.flatnonzero(d["feasible"])
    probs.append(jax.tree.map(lambda x, k=k: np.asarray(x)[k], (g, st, go, d["action"][:, :200])))
lib = jax.tree.map(lambda *x: np.concatenate(x), *probs)
lib = jax.tree.map(lambda *x: np.concatenate(x), lib, jax.tree.map(np.asarray, dm.mirrored(*lib)))
gL, sL, goL, uL = lib


def feats(g, s):
    roll = np.degrees(np.asarray(qm.roll_pitch(g.quat)[0]))
    yaw = np.asarray(qm.yaw(g.quat))
    rel = np.asarray(s.pos) - np.asarray(g.center)
    c, sn = np.cos(-yaw), np.sin(-yaw)
    rx = c * rel[:, 0] - sn * rel[:, 1]
    ry = sn * rel[:, 0] + c * rel[:, 1]
    return np.stack([roll / float(sys.argv[1]), rx / 0.2, ry / 0.2, rel[:, 2] / 0.2], 1), yaw


fL, yL = feats(gL, sL)
n = 256
gB, sB, goB = sample_problem_batch(env_cfg, jax.random.PRNGKey(999), n)
fB, yB = feats(gB, sB)
idx = np.argmin(((fB[:, None] - fL[None]) ** 2).sum(-1), 1)
print("median distance in features", np.median(np.sqrt(((fB - fL[idx]) ** 2).sum(-1))))


def moved(i, gb, goal_b, yaw_b):
    """Plan i's start moved to gate gb (yaw_b): rotate about z by yaw_b - yaw_i around the gate centres."""
    da = yaw_b - yL[i]
    c, s = np.cos(da), np.sin(da)
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    st = jax.tree.map(lambda x: np.asarray(x)[i], sL)
    pos = Rz @ (st.pos - gL.center[i]) + np.asarray(gb.center)
    vel = Rz @ st.vel
    quat = np.asarray(qm.quat_mul(qm.euler_quat(0.0, 0.0, da), st.quat))
    return st.replace(
        pos=jnp.asarray(pos, jnp.float32), vel=jnp.asarray(vel, jnp.float32), quat=jnp.asarray(quat, jnp.float32)
    )


take = lambda t, j: jax.tree.map(lambda x: x[j], t)
starts_m = [moved(int(idx[j]), take(gB, j), goB[j], yB[j]) for j in range(n)]
starts_m = jax.tree.map(lambda *x: jnp.stack(x), *starts_m)
cfg = tk.TrackingConfig()
trs = jax.jit(jax.vmap(lambda g, st, go, u: tk.build(cfg, P, g, st, go, u)))(gB, starts_m, goB, jnp.asarray(uL[idx]))
for sigma in (0.0, 0.1):
    out = dm.fly_tracked(env_cfg, trs, gB, sB, goB, jax.random.PRNGKey(1), 1, sigma)
    print(
        f"library teacher on {n} fresh starts, sigma {sigma}: success {out['success'].mean():.3f} clean {out['clean'].mean():.3f}",
        flush=True,
    )
