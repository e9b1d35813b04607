"""Stage 2 by state reading: fit SPEC §10's mask encoder and GRU to read the privileged expert's inputs from the
student's (masks and low-dim values); the frozen expert flies on the reading.

    python -m train.readout --out runs/readout [--teacher pretrained/expert_track] [--read state|pose|corners]
        [--rounds 1] [--episodes 64] [--steps 96] [--updates 300] [--batch 2] [--physics jax|mjx] [--eval-episodes 0]
    python -m train.evaluate --checkpoint runs/readout --suite train     # reported success rates (MJX)
    python -m viz.rollout --checkpoint runs/readout --out readout.mp4

The targets are the simulator's true values (no labels from the expert), so rounds after the first are flown by the
readout policy itself in a growing fraction of the episodes (``mjx_gap.algos.readout.train``). Re-running the same
command with the same --out resumes after the last round written; a larger --rounds extends a finished run. The
defaults are a CPU-sized run (minutes on 2 cores); at GPU scale thousands of episodes are needed.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys

from mjx_gap.algos.readout.train import READ_SIZES, ReadoutConfig


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    d = ReadoutConfig()
    ap.add_argument("--out", required=True, help="run directory to write (config.json, readout.msgpack, readout.json)")
    ap.add_argument("--teacher", default=d.teacher, help="stage-1 run directory of the privileged expert")
    ap.add_argument(
        "--read",
        default=d.read,
        choices=tuple(READ_SIZES),
        help="what the GRU reads (pose: the gate alone, the tracker filters the velocity; corners: a diagnosis)",
    )
    for name in ("rounds", "episodes", "steps", "updates", "batch", "chunk", "eval_episodes", "seed"):
        ap.add_argument("--" + name.replace("_", "-"), type=int, default=getattr(d, name))
    for name in ("beta", "lr", "noise", "val_fraction", "max_minutes"):
        ap.add_argument("--" + name.replace("_", "-"), type=float, default=getattr(d, name))
    ap.add_argument(
        "--pose-std-deg",
        type=float,
        nargs=2,
        default=d.pose_std_deg,
        metavar=("PSI", "PHI"),
        help="with --read pose: fuse the read pose with the prediction, these its errors [deg] (0 0: as read)",
    )
    ap.add_argument("--no-lr-decay", dest="lr_decay", action="store_false", help="keep the learning rate constant")
    ap.add_argument(
        "--before-crossing-only",
        dest="fit_after_crossing",
        action="store_false",
        help="fit only the steps before the crossing",
    )
    ap.add_argument("--physics", default=d.physics, choices=("jax", "mjx"), help="physics of the recorded flights")
    ap.add_argument(
        "--stop-after",
        type=int,
        default=None,
        metavar="R",
        help="stop once R rounds are written; the same command without it resumes",
    )
    a = ap.parse_args(argv)
    if not os.path.exists(os.path.join(a.teacher, "config.json")):
        ap.error(f"--teacher {a.teacher}: no config.json there (not a stage-1 run directory)")
    parent = os.path.dirname(os.path.abspath(a.out))
    if not os.path.isdir(parent):
        ap.error(f"--out {a.out}: the folder {parent} does not exist")
    if a.stop_after is not None and a.stop_after < 1:
        ap.error(f"--stop-after {a.stop_after}: must be at least 1")
    try:
        cfg = ReadoutConfig(**{f.name: getattr(a, f.name) for f in dataclasses.fields(ReadoutConfig)})
    except ValueError as e:
        ap.error(str(e))
    from mjx_gap.algos.readout.train import fit_readout

    print(
        f"readout of {cfg.read} ({READ_SIZES[cfg.read]} values) for {cfg.teacher}: {cfg.rounds} round(s) x "
        f"{cfg.episodes} episodes of {cfg.steps} steps, {cfg.updates} updates each ({cfg.physics} physics) -> "
        f"{a.out}",
        flush=True,
    )
    try:
        fit_readout(cfg, a.out, log=lambda s: print(s, flush=True), stop_after=a.stop_after)
    except ValueError as e:  # a directory holding another run or other settings
        ap.error(str(e))
    print(f"wrote {a.out} (evaluate: python -m train.evaluate --checkpoint {a.out})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
