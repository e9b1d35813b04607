"""The teacher term's imitation error of a visual student along its own flights, by start distribution: the
student (``init_from``) flies consecutive QPG horizons (actor unchanged) from the training curriculum's starts and
from SPEC §5's alone, and the mean ‖tanh μ − teacher's action‖² is printed per horizon and in all, with the share of
steps in each phase.

    python docs/results/stage2/s31_cpu/imitation_starts.py STUDENT [--envs 64] [--horizon 32] [--horizons 4]
"""

import argparse
import dataclasses

import jax
import numpy as np

from mjx_gap.algos.qpg.train import init_from_run, trainer_parts
from mjx_gap.train.visual import build_config, make_parser


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("student")
    ap.add_argument("--teacher", default="pretrained/expert_track")
    ap.add_argument("--envs", type=int, default=64)
    ap.add_argument("--horizon", type=int, default=32)
    ap.add_argument("--horizons", type=int, default=4)
    a = ap.parse_args()
    argv = [
        "--critic-from",
        a.teacher,
        "--physics",
        "jax",
        "--num-envs",
        str(a.envs),
        "--horizon",
        str(a.horizon),
        "--set",
        f"init_from={a.student}",
        "--set",
        "env.lowdim_prev_action=false",
        "--set",
        f"teacher_from={a.teacher}",
        "--set",
        "teacher_weight=1",
        "--set",
        "qpg_weight=0",
    ]
    base = build_config(make_parser().parse_args(argv))
    for name, env in (
        ("curriculum", base.env),
        ("SPEC", dataclasses.replace(base.env, start_near_gate=0.0, start_past_gate=0.0)),
    ):
        cfg = dataclasses.replace(base, env=env)
        parts = trainer_parts(cfg)
        ts = init_from_run(jax.jit(parts["init"])(jax.random.PRNGKey(0)), a.student)
        loss = jax.jit(parts["rollout_loss"])
        per = []
        for k in range(a.horizons):
            eps = jax.random.normal(jax.random.PRNGKey(100 + k), (cfg.horizon, cfg.num_envs, 4))
            _, ((env_final, carry_final), traj) = loss(ts.actor_params, ts, eps)
            per.append(np.asarray(traj["imitation"]))
            ts = ts.replace(env_state=env_final, actor_carry=carry_final)
        err = np.stack(per)  # (horizons, h, E)
        print(
            f"{name:10s} starts: imitation error per horizon "
            f"{' '.join(f'{x:.4f}' for x in err.mean(axis=(1, 2)))}; in all {err.mean():.4f}, "
            f"median {np.median(err):.4f}, p90 {np.percentile(err, 90):.4f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
