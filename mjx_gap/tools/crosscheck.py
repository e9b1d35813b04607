"""Cross-check the analytic OBB collision test against MJX contacts on random poses near the gate.

    python -m mjx_gap.tools.crosscheck --poses 10000 [--shape rectangle] [--seed 0] [--json out.json]

Prints the agreement table: agree / disagree counts, and for every disagreement how far from touching
the pose is (the analytic signed separation). Disagreements inside the --band (1 mm) are expected from
float32 and MJX's inexact box-box depths; outside it they are failures (exit code 1).
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from mjx_gap import math as qm
from mjx_gap.geometry import SHAPES, Gate, box_gate_separation
from mjx_gap.physics import mjx_collision


def near_touching(key, pos, quat, gate: Gate, width: float = 5e-3, iters: int = 30):
    """Move each colliding pose along -x_g by bisection until it just touches, then by U(±width).

    Poses that do not collide are returned unchanged. pos (n, 3), quat (n, 4)."""
    sep = jax.vmap(lambda p, q: box_gate_separation(p, q, gate))
    ax = gate.rot()[:, 0]
    x0 = (pos - gate.center) @ ax
    far = jnp.full_like(x0, -0.7) - x0  # shift that puts the box clear of the slab
    inside = sep(pos, quat) < 0
    lo, hi = jnp.zeros_like(x0), far  # lo: colliding shift, hi: free shift

    def body(_, lh):
        lo, hi = lh
        mid = 0.5 * (lo + hi)
        hit = sep(pos + mid[:, None] * ax, quat) < 0
        return jnp.where(hit, mid, lo), jnp.where(hit, hi, mid)

    lo, hi = jax.lax.fori_loop(0, iters, body, (lo, hi))
    jitter = jax.random.uniform(key, x0.shape, minval=-width, maxval=width)
    shift = jnp.where(inside, 0.5 * (lo + hi) + jitter, 0.0)
    return pos + shift[:, None] * ax, quat


def sample_poses(key, n: int, gate: Gate):
    """Poses near the gate: centroid within ±0.25 m (x_g), ±0.45 m (y_g), ±0.35 m (z_g); attitude within
    ±90° roll, ±30° pitch, ±30° yaw of the gate's. Returns pos (n, 3), quat (n, 4)."""
    k1, k2 = jax.random.split(key)
    local = jax.random.uniform(k1, (n, 3), minval=-1.0, maxval=1.0) * jnp.array([0.25, 0.45, 0.35])
    ang = jax.random.uniform(k2, (n, 3), minval=-1.0, maxval=1.0) * jnp.deg2rad(jnp.array([90.0, 30.0, 30.0]))
    pos = gate.center + local @ gate.rot().T
    q_rel = jax.vmap(qm.euler_quat)(ang[:, 0], ang[:, 1], ang[:, 2])
    quat = qm.quat_mul(jnp.broadcast_to(gate.quat, q_rel.shape), q_rel)
    return pos, quat


@dataclasses.dataclass
class CrossCheck:
    poses: int
    agree: int
    disagree: int
    disagree_outside_band: int
    analytic_collisions: int
    mjx_collisions: int
    band_m: float
    disagreement_separations_m: list
    seconds: float

    def table(self) -> str:
        rows = [
            ("poses", self.poses),
            ("agree", self.agree),
            ("disagree", self.disagree),
            (f"disagree outside ±{self.band_m * 1e3:.1f} mm", self.disagree_outside_band),
            ("collisions (analytic)", self.analytic_collisions),
            ("collisions (MJX)", self.mjx_collisions),
        ]
        lines = [f"{'':<28}{'count':>10}", "-" * 38] + [f"{k:<28}{v:>10}" for k, v in rows]
        if self.disagreement_separations_m:
            seps = ", ".join(f"{s * 1e3:+.2f}" for s in self.disagreement_separations_m[:20])
            lines.append(f"disagreements: analytic separation [mm]: {seps}")
        lines.append(f"({self.seconds:.1f} s)")
        return "\n".join(lines)


def crosscheck(
    n: int = 10000, shape: str = "rectangle", seed: int = 0, band: float = 1e-3, batch: int = 1000, near: bool = True
):
    """Run the cross-check on n poses around a randomly posed gate of ``shape``; with ``near``, half of
    them are moved to within 5 mm of touching."""
    if shape not in SHAPES:
        raise ValueError(f"unknown shape {shape!r}; expected one of {SHAPES}")
    t0 = time.time()
    key = jax.random.PRNGKey(seed)
    kg, kp = jax.random.split(key)
    roll, yaw = jax.random.uniform(kg, (2,), minval=-1.0, maxval=1.0) * jnp.array([np.pi / 2, np.pi / 9])
    gate = Gate.shape(shape, jnp.array([0.0, 0.0, 1.4]), roll, yaw)
    kp, kn = jax.random.split(kp)
    pos, quat = sample_poses(kp, n, gate)
    if near:  # every other pose moved to within ±5 mm of touching
        npos, _ = jax.jit(lambda p, q: near_touching(kn, p, q, gate))(pos, quat)
        pos = pos.at[1::2].set(npos[1::2])
    sep_fn = jax.jit(jax.vmap(lambda p, q: box_gate_separation(p, q, gate)))
    mjx_fn = jax.jit(jax.vmap(lambda p, q: mjx_collision(p, q, gate)))
    seps, hits = [], []
    for i in range(0, n, batch):
        seps.append(np.asarray(sep_fn(pos[i : i + batch], quat[i : i + batch])))
        hits.append(np.asarray(mjx_fn(pos[i : i + batch], quat[i : i + batch])))
    sep = np.concatenate(seps)
    hit_mjx = np.concatenate(hits)
    hit_ana = sep < 0
    dis = hit_ana != hit_mjx
    return CrossCheck(
        poses=n,
        agree=int((~dis).sum()),
        disagree=int(dis.sum()),
        disagree_outside_band=int((dis & (np.abs(sep) > band)).sum()),
        analytic_collisions=int(hit_ana.sum()),
        mjx_collisions=int(hit_mjx.sum()),
        band_m=band,
        disagreement_separations_m=sorted(sep[dis].tolist(), key=abs),
        seconds=time.time() - t0,
    )


def main(argv=None):
    import argparse

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--poses", type=int, default=10000)
    ap.add_argument("--shape", default="rectangle", choices=SHAPES)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--band", type=float, default=1e-3, help="tolerated band around touching [m]")
    ap.add_argument("--uniform", action="store_true", help="only uniform poses (no near-touching half)")
    ap.add_argument("--json", default=None, help="also write the results as JSON here")
    a = ap.parse_args(argv)
    if a.poses < 1:
        ap.error("--poses must be positive")
    res = crosscheck(a.poses, a.shape, a.seed, a.band, near=not a.uniform)
    print(f"collision cross-check: analytic SAT vs MJX contacts, shape={a.shape}, seed={a.seed}")
    print(res.table())
    if a.json:
        with open(a.json, "w") as f:
            json.dump(dataclasses.asdict(res), f, indent=2)
    return 0 if res.disagree_outside_band == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
