"""How well does "repeat the previous action" predict the teacher's label? (nineteenth session)

    python docs/results/stage2/s19_cpu/copy_baseline.py RUN

The visual actor's low-dimensional input holds the previous executed action (SPEC §10, ×10), and in the teacher's
flights that is the teacher's own previous action plus the flight noise. Reads RUN's recorded flights
(flights/round_R.msgpack) and prints, per round, the distillation loss (mean over valid steps of ‖a − label‖²) of
the predictor a = previous action, beside the loss of the constant mean label: if copying is as good as the trained
student, the fit can be met without the masks.
"""

import glob
import sys

import flax.serialization
import numpy as np

from mjx_gap.env import LOWDIM_GAIN


def losses(rec: dict) -> str:
    valid = np.asarray(rec["valid"], bool)  # (n, T)
    label = np.asarray(rec["label"])  # (n, T, 4)
    prev = np.asarray(rec["lowdim"])[..., 8:12] / LOWDIM_GAIN  # the previous executed action (hover at the first step)
    if not np.any(prev[valid]):
        return "the low-dim input holds no previous action (env.lowdim_prev_action = False): nothing to copy"
    sq = (prev - label) ** 2
    later = valid.copy()
    later[:, 0] = False
    const = np.sum((label[valid].mean(0) - label) ** 2, -1)[valid].mean()
    return (
        f"{int(valid.sum())} steps; copy previous action {sq.sum(-1)[valid].mean():.4f} (after step 0: "
        f"{sq.sum(-1)[later].mean():.4f}; per component {np.round(sq[valid].mean(0), 4)}); constant mean label "
        f"{const:.4f}"
    )


if __name__ == "__main__":
    for path in sorted(glob.glob(f"{sys.argv[1]}/flights/round_*.msgpack")):
        with open(path, "rb") as f:
            print(f"{path}: {losses(flax.serialization.msgpack_restore(f.read())['records'])}", flush=True)
