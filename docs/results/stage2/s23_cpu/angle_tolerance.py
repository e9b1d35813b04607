"""Which parts of the gate's pose must a student read, and how precisely? (twenty-third session)

    python docs/results/stage2/s23_cpu/angle_tolerance.py OUT.json [--episodes 128]

The student's low-dimensional values hold its roll, pitch and the goal in the body frame, and SPEC's goal lies
``goal_offset`` (1.5 m) beyond the gate's centre along the gate's yawed normal. So the gate's corners follow
from the low-dimensional values and two angles the masks must supply: the gate's yaw relative to the drone and
the gate's roll. This script flies ``pretrained/expert_track`` (SPEC's full distribution, pure-JAX physics) with
its 12 corner values replaced by those of a gate posed with one error drawn per episode and held (Gaussian, std
``sigma``):

- ``roll``: the opening turned about its normal through its centre by the error (degrees);
- ``yaw_goal``: the gate turned about the vertical through the goal (degrees): a student that places the gate's
  centre from the goal and misreads the yaw; the centre moves by ``goal_offset`` times the error;
- ``yaw_centre``: the same turn about the gate's own centre (a student that also reads the centre);
- ``centre``: the whole opening shifted by an isotropic error (centimetres);
- ``bearing``: the whole opening turned about the drone by an isotropic rotation vector (degrees): an error in
  the direction in which the gate is seen, which shrinks with the distance;
- ``range``: the opening's distance from the drone scaled by (1 + error) (per cent).

``relative_quat`` (no error) gives the teacher its attitude with the yaw measured from the gate's (the frame in
which the gate has yaw 0; every other input is in the body frame and does not change): the student knows no
absolute yaw, so a teacher that flies as well on this input needs none. Everything is computed from the
privileged observation alone (corner order of ``env.bounding_corners``: (+w,+h), (+w,-h), (-w,-h), (-w,+h)).
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import jax
import jax.numpy as jnp

from mjx_gap import math as qm
from mjx_gap.env import full_distribution
from mjx_gap.evaluation import evaluate
from mjx_gap.policy import Policy, load_policy, make_policy

TEACHER = "pretrained/expert_track"
DEFAULT_SIGMAS = dict(
    roll=[2.0, 5.0, 10.0],
    yaw_goal=[0.5, 1.0, 2.0, 5.0],
    yaw_centre=[2.0, 5.0, 10.0],
    centre=[1.0, 2.0, 5.0],
    bearing=[0.25, 0.5, 1.0, 2.0],
    range=[1.0, 2.0, 5.0, 10.0],
)


def _rotate(v, axis, angle):
    """Rotate the rows of v (N, 3) about the unit axis (3,) by angle (Rodrigues)."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    return v * c + jnp.cross(axis, v) * s + jnp.outer(v @ axis, axis) * (1.0 - c)


def gate_frame(corners_b):
    """Centre (3,) and unit axes x (normal), y (width), z (height) of the opening, all in the body frame."""
    c0, c1, c2, c3 = corners_b
    centre = corners_b.mean(0)
    y = c0 + c1 - c2 - c3
    z = c0 - c1 - c2 + c3
    y = y / jnp.linalg.norm(y)
    z = z / jnp.linalg.norm(z)
    return centre, jnp.cross(y, z), y, z


def perturb(kind, priv, err):
    """The privileged observation (29,) with its corners (and for ``relative_quat`` its attitude) replaced."""
    quat, corners, goal = priv[3:7], priv[10:22].reshape(4, 3), priv[22:25]
    centre, x_b, _, _ = gate_frame(corners)
    r = qm.quat_to_rot(quat)  # body -> world
    up_b = r[2]  # world z in the body frame
    if kind == "roll":
        corners = centre + _rotate(corners - centre, x_b, jnp.radians(err[0]))
    elif kind == "yaw_goal":
        corners = goal + _rotate(corners - goal, up_b, jnp.radians(err[0]))
    elif kind == "yaw_centre":
        corners = centre + _rotate(corners - centre, up_b, jnp.radians(err[0]))
    elif kind == "centre":
        corners = corners + 0.01 * err
    elif kind == "bearing":
        angle = jnp.radians(jnp.linalg.norm(err))
        axis = err / jnp.maximum(jnp.linalg.norm(err), 1e-12)
        corners = _rotate(corners, axis, angle)
    elif kind == "range":
        corners = corners * (1.0 + 0.01 * err[0])
    elif kind == "relative_quat":
        n_w = r @ x_b
        psi_g = jnp.arctan2(n_w[1], n_w[0])
        quat = qm.quat_mul(qm.axis_angle_quat(jnp.array([0.0, 0.0, 1.0]), -psi_g), quat)
    elif kind != "none":
        raise ValueError(f"unknown perturbation {kind!r}")
    return priv.at[3:7].set(quat).at[10:22].set(corners.reshape(-1))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out")
    ap.add_argument("--episodes", type=int, default=128)
    ap.add_argument("--kinds", nargs="+", default=["none", "relative_quat", *DEFAULT_SIGMAS])
    a = ap.parse_args()

    tcfg, actor, stats, _, _ = load_policy(TEACHER)
    env_cfg = dataclasses.replace(full_distribution(tcfg.env), physics="jax")
    teacher = make_policy(tcfg, actor, stats)

    def make(kind):
        # carry: [step counter, 3 held errors], drawn at step 0 keyed by the bits of the world's first corner
        # values (worlds so draw different errors), then held.
        def apply(params, obs, carry):
            sigma, seed = params
            priv = obs["privileged"]
            k = jax.random.fold_in(seed, jax.lax.bitcast_convert_type(priv[10] + priv[11], jnp.int32))
            err = jnp.where(carry[0] == 0, sigma * jax.random.normal(k, (3,)), carry[1:])
            act, _ = teacher.step(dict(obs, privileged=perturb(kind, priv, err)), jnp.zeros(0))
            return act, jnp.concatenate([carry[:1] + 1, err])

        return apply

    rows = []
    for kind in a.kinds:
        apply = make(kind)
        for s in DEFAULT_SIGMAS.get(kind, [0.0]):
            pol = Policy(apply, (jnp.float32(s), jax.random.PRNGKey(11)), 4)
            r = evaluate(env_cfg, pol, jax.random.PRNGKey(0), a.episodes, batch=min(128, a.episodes))
            rows.append(
                dict(
                    kind=kind,
                    sigma=s,
                    success=r["success"],
                    clean=r["clean"],
                    collision=r["collision"],
                    under_roll_deg=r["under_roll_deg"],
                )
            )
            print(
                f"{kind:>13} sigma {s:4.1f}: success {r['success']:.3f}, clean {r['clean']:.3f}, collision "
                f"{r['collision']:.3f}, median under-roll {r['under_roll_deg']:+.0f} deg",
                flush=True,
            )
            with open(a.out, "w") as f:
                json.dump(dict(args=vars(a), rows=rows), f, indent=2)


if __name__ == "__main__":
    main()
