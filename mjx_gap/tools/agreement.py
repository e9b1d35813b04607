"""MJX full model against the pure-JAX full model over open-loop rollouts (SPEC §4.2).

    python -m mjx_gap.tools.agreement [--rollouts 8] [--seconds 1.0] [--seed 0]

Prints the largest position, velocity and attitude differences, and the integrator bound
½ max|a| Δt_p t that the position difference must stay under (plus float32 slack).
"""

from __future__ import annotations

import argparse
import sys

import jax
import jax.numpy as jnp
import numpy as np

from mjx_gap import math as qm
from mjx_gap.geometry import Gate
from mjx_gap.physics import QuadState, full_step
from mjx_gap.plant import PlantParams


def compare(rollouts=8, seconds=1.0, seed=0, params=PlantParams()):
    rng = np.random.default_rng(seed)
    steps = int(round(seconds / 0.01))
    gate = Gate.rectangle(jnp.array([50.0, 0.0, 1.4]), 0.0, 0.0)
    hover = params.hover_action
    acts = hover + np.concatenate(
        [0.1 * rng.uniform(-1, 1, (rollouts, steps, 1)), 0.3 * rng.uniform(-1, 1, (rollouts, steps, 3))], -1
    )
    acts = jnp.asarray(acts, jnp.float32)
    s0 = QuadState.at_rest(jnp.array([0.0, 0.0, 1.4]), jnp.array([1.0, 0.0, 0.0, 0.0]), params)

    def run(backend):
        def body(s, a):
            s, _ = full_step(params, s, a, gate, backend=backend)
            return s, s

        return jax.jit(jax.vmap(lambda a: jax.lax.scan(body, s0, a)[1]))(acts)

    m, j = run("mjx"), run("jax")
    dp = np.linalg.norm(np.asarray(m.pos - j.pos), axis=-1)
    dv = np.linalg.norm(np.asarray(m.vel - j.vel), axis=-1)
    dq = np.abs(np.asarray(qm.quat_mul(m.quat, qm.quat_conj(j.quat))[..., 1:])).max(-1) * 2  # ≈ angle [rad]
    a_max = float(((acts[..., 0] + 1) * 0.5 * params.thrust_max).max()) / params.mass + 9.81
    bound = 0.5 * a_max * 1e-3 * seconds
    return dict(
        max_pos_m=float(dp.max()),
        max_vel_mps=float(dv.max()),
        max_att_rad=float(dq.max()),
        pos_bound_m=bound,
        rollouts=rollouts,
        seconds=seconds,
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rollouts", type=int, default=8)
    ap.add_argument("--seconds", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    r = compare(a.rollouts, a.seconds, a.seed)
    print(f"MJX vs pure-JAX full model, {r['rollouts']} open-loop rollouts of {r['seconds']} s:")
    print(
        f"  max |Δp| = {r['max_pos_m'] * 1e3:.3f} mm   (integrator bound ½·max|a|·Δt_p·t = {r['pos_bound_m'] * 1e3:.3f} mm)"
    )
    print(f"  max |Δv| = {r['max_vel_mps'] * 1e3:.3f} mm/s")
    print(f"  max attitude difference = {r['max_att_rad']:.2e} rad")
    return 0 if r["max_pos_m"] <= r["pos_bound_m"] + 5e-4 else 1


if __name__ == "__main__":
    sys.exit(main())
