"""How precisely must a learned reading of the gate's pose be, when the model-based filter does the rest?
(thirty-seventh session)

    python docs/results/stage2/s37_cpu/pose_tolerance.py [--episodes 128] [--physics jax]

Relative to the drone the gate has two unknowns, the drone's yaw measured from the gate's (ψ) and the gate's roll
(φ) (``mjx_gap.estimate``); the rest of the privileged observation follows from the low-dimensional values, the
velocity included (the tracker's Kalman filter of the position relative to the goal, which with ``relative_yaw`` does
not depend on ψ). ``estimate.track_pose`` takes the pose from outside instead of fitting it to the mask. This flies
``pretrained/expert_track`` on that filter's estimate over SPEC's distribution (key 7, the same episodes for every
variant) with the pose given as the truth (``estimate.pose_of`` of the true privileged observation) plus one error:
held offsets of ψ or φ, or white noise on them drawn afresh every step, the noisy pose taken as given or, in the
rows "filtered", fused with the prediction (``TrackerConfig.pose_std`` set to the noise's level). The row "fitted" is
the tracker itself (``estimate.track``: the pose fitted to the mask's pixels), as ``train.evaluate --tracker`` flies
it.
"""

import argparse
import dataclasses

import jax
import jax.numpy as jnp

from mjx_gap import estimate
from mjx_gap.env import full_distribution
from mjx_gap.evaluation import evaluate
from mjx_gap.policy import Policy, load_policy, make_policy


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=128)
    ap.add_argument("--physics", choices=("jax", "mjx"), default="jax")
    ap.add_argument("--only", nargs="*", default=None, help="run only the variants whose names start with these")
    a = ap.parse_args()
    tcfg, actor, stats, _, _ = load_policy("pretrained/expert_track")
    env_cfg = dataclasses.replace(full_distribution(tcfg.env), physics=a.physics, visual=True, lowdim_prev_action=True)
    tc = estimate.TrackerConfig.from_env(env_cfg)
    teacher = make_policy(tcfg, actor, stats)
    n = estimate.STATE_SIZE

    def given(offset=(0.0, 0.0), noise=(0.0, 0.0), pose_std=(0.0, 0.0)):
        """The pose given as the truth + a held offset + white noise [rad]; carry: the tracker state, a step
        counter and the episode's first corner value (the noise's key)."""
        tcf = dataclasses.replace(tc, pose_std=pose_std)

        def apply(p, obs, carry):
            state, count, seed = carry[:n], carry[n], carry[n + 1]
            seed = jnp.where(count == 0, obs["privileged"][10], seed)
            key = jax.random.fold_in(jax.random.PRNGKey(0), jnp.int32(count) * 7919 + jnp.int32(seed * 1e4))
            pose = estimate.pose_of(obs["privileged"], tc) + jnp.asarray(offset)
            pose = pose + jnp.asarray(noise) * jax.random.normal(key, (2,))
            state = estimate.track_pose(state, pose, estimate.lit_enough(obs["mask"], tc), obs["lowdim"], tcf)
            act, _ = teacher.step(dict(privileged=estimate.privileged(state, obs["lowdim"], tc)), jnp.zeros(0))
            return act, jnp.concatenate([state, jnp.stack([count + 1, seed])])

        return Policy(apply, None, n + 2)

    rad = jnp.radians
    runs = [("true pose", given()), ("fitted (the tracker)", estimate.tracking_policy(teacher, tc))]
    runs += [(f"psi + {d:g} deg (held)", given((float(rad(d)), 0.0))) for d in (0.5, 1.0, 2.0, 4.0)]
    runs += [(f"phi + {d:g} deg (held)", given((0.0, float(rad(d))))) for d in (1.0, 2.0, 5.0)]
    runs += [(f"psi white noise {d:g} deg a step", given(noise=(float(rad(d)), 0.0))) for d in (1.0, 3.0)]
    runs += [(f"phi white noise {d:g} deg a step", given(noise=(0.0, float(rad(d))))) for d in (2.0, 5.0)]
    for d_psi, d_phi in ((1.0, 2.0), (3.0, 5.0), (10.0, 10.0)):
        noise = (float(rad(d_psi)), float(rad(d_phi)))
        runs += [
            (f"filtered: psi, phi white noise {d_psi:g}, {d_phi:g} deg a step", given(noise=noise, pose_std=noise))
        ]
    for name, pol in runs:
        if a.only and not any(name.startswith(o) for o in a.only):
            continue
        r = evaluate(env_cfg, pol, jax.random.PRNGKey(7), a.episodes, batch=min(64, a.episodes))
        print(
            f"{name}: success {r['success']:.3f}, clean {r['clean']:.3f}, collision {r['collision']:.3f}, floor "
            f"{r['floor']:.3f}, out of bounds {r['out_of_bounds']:.3f} ({a.episodes} episodes, "
            f"physics={a.physics})",
            flush=True,
        )


if __name__ == "__main__":
    main()
