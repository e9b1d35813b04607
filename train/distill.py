"""Stage 2 by distillation: fit the visual actor (CNN+GRU on gate masks) to the privileged expert's actions.

    python -m train.distill --teacher pretrained/expert_track --out runs/distill [--rounds 4] [--episodes 256]
        [--updates 1000] [--single-camera] [--physics mjx] [--init-from EARLIER_RUN]
    python -m train.evaluate --checkpoint runs/distill                       # the student over 1,000 episodes
    python -m train.visual --critic-from pretrained/expert_track --set init_from=runs/distill --out runs/vis
                                                                             # QPG fine-tune, warm critic

DAgger (``mjx_gap.algos.distill.train``): round r flies ``--episodes`` episodes in which the teacher acts with
probability beta ** r and the student otherwise; the teacher labels every step; the student is fitted to all
rounds' labels. The output is a stage-2 run directory whose critic is the teacher's. Re-running the same command
with the same --out resumes after the last round written, exactly (the run directory keeps each round's flights);
with a larger --rounds and otherwise the same options it extends a finished run.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys

from mjx_gap.algos.distill.train import DistillConfig


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    d = DistillConfig()
    ap.add_argument("--teacher", default=d.teacher, help="stage-1 run directory (privileged actor) that labels")
    ap.add_argument("--out", required=True, help="run directory to write (policy.msgpack, config.json, distill.json)")
    ints = ("rounds", "episodes", "updates", "batch", "window", "eval_episodes", "val_episodes", "chunk", "seed")
    for name in (*ints, "refresh_every"):
        ap.add_argument("--" + name.replace("_", "-"), type=int, default=getattr(d, name))
    for name in ("lr", "grad_clip", "beta", "noise", "aux_weight"):
        ap.add_argument("--" + name.replace("_", "-"), type=float, default=getattr(d, name))
    ap.add_argument("--curriculum-starts", dest="spec_starts", action="store_false",
                    help="fly from the training config's curriculum starts instead of SPEC's resets")  # fmt: skip
    ap.add_argument("--init-from", default="", metavar="RUN",
                    help="start the student from this run's visual actor (a longer fit of an earlier student)")  # fmt: skip
    ap.add_argument("--stop-after", type=int, default=None, metavar="R",
                    help="stop once R rounds are written; the same command without it resumes exactly")  # fmt: skip
    ap.add_argument("--single-camera", action="store_true", help="one 84x150 forward view (ablation)")
    ap.add_argument("--physics", choices=("mjx", "jax"), default=None, help="physics of the flights (the teacher's)")
    ap.add_argument("--set", action="append", metavar="KEY=VALUE", help="student QPGConfig or env.FIELD; repeatable")
    a = ap.parse_args(argv)
    if not os.path.exists(os.path.join(a.teacher, "config.json")):
        ap.error(f"--teacher {a.teacher}: no config.json there (not a stage-1 run directory)")
    parent = os.path.dirname(os.path.abspath(a.out))
    if not os.path.isdir(parent):
        ap.error(f"--out {a.out}: the folder {parent} does not exist")
    if a.init_from and not os.path.exists(os.path.join(a.init_from, "policy.msgpack")):
        ap.error(f"--init-from {a.init_from}: no policy.msgpack there (not a run directory)")
    if a.stop_after is not None and a.stop_after < 1:
        ap.error(f"--stop-after {a.stop_after}: must be at least 1")
    try:
        cfg = DistillConfig(**{f.name: getattr(a, f.name) for f in dataclasses.fields(DistillConfig)})
    except ValueError as e:
        ap.error(str(e))
    from mjx_gap.algos.distill.train import distill
    from train.visual import build_config, make_parser

    vis = ["--critic-from", a.teacher] + (["--single-camera"] if a.single_camera else [])
    vis += ["--physics", a.physics] if a.physics else []
    for item in a.set or ():
        vis += ["--set", item]
    student = build_config(make_parser().parse_args(vis))
    print(f"distil {a.teacher} into the visual actor (cameras={student.env.cameras}, physics={student.env.physics}): "
          f"{cfg.rounds} rounds x {cfg.episodes} episodes, {cfg.updates} updates each -> {a.out}", flush=True)  # fmt: skip
    distill(cfg, student, a.out, log=lambda s: print(s, flush=True), stop_after=a.stop_after)
    print(f"wrote {a.out} (evaluate: python -m train.evaluate --checkpoint {a.out})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
