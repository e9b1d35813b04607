"""Post-pass flights of a checkpoint on level gates: height, speed and the target critic's value along them."""
import dataclasses, sys
import jax, jax.numpy as jnp, numpy as np
from mjx_gap.env import GapEnv, full_distribution, limit_gate_roll, step_frozen
from mjx_gap.networks import Critic
from mjx_gap.policy import load_policy, make_policy

ckpt = sys.argv[1]
cfg, ap, stats, cp, tp = load_policy(ckpt)
env_cfg = limit_gate_roll(dataclasses.replace(full_distribution(cfg.env), physics="jax"), 0.0)
env = GapEnv(env_cfg)
pol = make_policy(cfg, ap, stats)
critic = Critic(cfg.net.hidden, cfg.net.layer_norm)
E = 64
s = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(1), E))

def body(s, _):
    a, _ = jax.vmap(pol.step)(s.obs, jnp.zeros((E, 0)))
    v = critic.apply(tp, stats.normalize(s.obs["privileged"]))
    n = step_frozen(env, s, a)
    out = dict(z=s.quad.pos[:, 2], speed=jnp.linalg.norm(s.quad.vel, axis=-1), passed=s.passed, done=s.done,
               v=v, r=n.reward * cfg.reward_scale, vz=s.quad.vel[:, 2], thrust=a[:, 0],
               dgoal=jnp.linalg.norm(s.goal - s.quad.pos, axis=-1), floor=n.metrics["crashed_floor"])
    return n, out

_, tr = jax.jit(lambda s: jax.lax.scan(body, s, None, length=500))(s)
tr = {k: np.asarray(v) for k, v in tr.items()}
alive = ~tr["done"]
for e in range(8):
    st = np.where(alive[:, e])[0]
    last = st[-1]
    ps = np.where(tr["passed"][:, e] & alive[:, e])[0]
    p0 = ps[0] if len(ps) else None
    print(f"world {e}: steps {last+1}, pass at {p0}, floor {bool(tr['floor'][last, e])}")
    idx = sorted(set([0, 10] + ([p0 - 5, p0, p0 + 10, p0 + 20, p0 + 40] if p0 is not None else []) + [last - 10, last - 3, last]))
    for k in idx:
        if 0 <= k <= last:
            print(f"   k {k:3d} z {tr['z'][k,e]:5.2f} vz {tr['vz'][k,e]:+5.2f} |v| {tr['speed'][k,e]:4.2f} d_goal {tr['dgoal'][k,e]:4.2f} "
                  f"u_T {tr['thrust'][k,e]:+.2f} V {tr['v'][k,e]:+8.2f} r {tr['r'][k,e]:+6.2f} P {int(tr['passed'][k,e])}")
# value of hovering at the goal, P = 1, zero velocity
g = s.replace(quad=s.quad.replace(pos=s.goal, vel=jnp.zeros_like(s.quad.vel), quat=jnp.tile(jnp.array([1.0, 0, 0, 0]), (E, 1)) if False else s.quad.quat), passed=jnp.ones(E, bool))
g = g.replace(obs=jax.vmap(env.observe)(g, jax.random.split(jax.random.PRNGKey(2), E)))
print("V at the goal, still (P=1):", np.round(np.asarray(critic.apply(tp, stats.normalize(g.obs["privileged"])))[:8], 2))
print("fraction floor:", float(np.mean([tr['floor'][np.where(alive[:, e])[0][-1], e] for e in range(E)])))
