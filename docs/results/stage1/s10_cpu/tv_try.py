import dataclasses
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from mjx_gap.env import GapEnv, full_distribution
from mjx_gap.physics import QuadState, full_step
from mjx_gap.rundir import load_config
from mjx_gap.tools.feasibility import _frozen_step, _start_state, sample_problem_batch

env_cfg = dataclasses.replace(full_distribution(load_config("pretrained/expert").env), physics="jax")
env = GapEnv(env_cfg)
P = env_cfg.params
d = dict(np.load("runs/s9/yaw_101.npz"))
n = d["action"].shape[0]
gates, starts, goals = sample_problem_batch(env_cfg, jax.random.PRNGKey(101), n)
S = 200
U = jnp.asarray(d["action"][:, :S], jnp.float32)


def vec2q(x):
    return QuadState(x[0:3], x[3:6], x[6:10], x[10:13], x[13:16], x[16])


def f(x, u, gate):
    return full_step(P, vec2q(x), u, gate, backend="jax", collisions=False)[0].as_vector()


def nominal(x0, us, gate):
    def body(x, u):
        nx = f(x, u, gate)
        return nx, x

    _, xs = jax.lax.scan(body, x0, us)
    return xs  # (S,17) states before each action


qd = float(sys.argv[1]) if len(sys.argv) > 1 else 1.0
wq = jnp.array([100.0] * 3 + [10.0] * 3 + [30.0] * 4 + [0.0] * 3 + [0.1] * 3 + [0.0]) * qd
R = jnp.eye(4)


def gains(xs, us, gate):
    A = jax.vmap(jax.jacfwd(f, 0), (0, 0, None))(xs, us, gate)
    B = jax.vmap(jax.jacfwd(f, 1), (0, 0, None))(xs, us, gate)
    Q = jnp.diag(wq)

    def back(Pm, ab):
        a, b = ab
        K = jnp.linalg.solve(R + b.T @ Pm @ b, b.T @ Pm @ a)
        Pn = Q + a.T @ Pm @ (a - b @ K)
        Pn = 0.5 * (Pn + Pn.T)
        return Pn, K

    _, K = jax.lax.scan(back, Q, (A, B), reverse=True)
    return K


t0 = time.time()
xs = jax.jit(jax.vmap(nominal))(starts.as_vector(), U, gates)
K = jax.jit(jax.vmap(gains))(xs, U, gates)
print("gains", K.shape, f"{time.time() - t0:.1f}s", "max |K|", float(jnp.abs(K).max()), flush=True)


def fly(key, sigma, closed, pos_noise):
    def one(k, gate, start, goal, xs, us, K):
        k1, k2 = jax.random.split(k)
        st = start.replace(pos=start.pos + pos_noise * jax.random.normal(k1, (3,)))
        s0 = _start_state(env, gate, st, goal)

        def body(s, inp):
            i, kk = inp
            x = s.quad.as_vector()
            u = us[i] - closed * (K[i] @ (x - xs[i]))
            u = jnp.clip(u + sigma * jax.random.normal(kk, (4,)), -1, 1)
            nxt = _frozen_step(env, s, u)
            return nxt, None

        fin, _ = jax.lax.scan(body, s0, (jnp.arange(S), jax.random.split(k2, S)))
        m = fin.metrics
        return m["clean"] & ~fin.done, jnp.linalg.norm(fin.quad.pos - goal)

    return jax.jit(jax.vmap(one))(jax.random.split(key, n), gates, starts, goals, xs, U, K)


feas = d["feasible"]
print("feasible plans", feas.sum(), "/", n)
for closed in (0.0, 1.0):
    for sigma, pn in ((0.0, 0.0), (0.05, 0.0), (0.1, 0.0), (0.0, 0.05), (0.1, 0.05)):
        ok, dg = fly(jax.random.PRNGKey(7), sigma, closed, pn)
        ok = np.asarray(ok) & (np.asarray(dg) < 0.3)
        print(f"closed={closed} sigma={sigma} pos_noise={pn}: clean+at goal {ok[feas].mean():.2f}", flush=True)
