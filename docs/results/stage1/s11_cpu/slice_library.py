"""The first N plans of a plan library (train.bc --track-library-out) as a library of their own.

    python docs/results/stage1/s11_cpu/slice_library.py runs/s11/lib_cpu.npz 4302 runs/s11/lib_4302.npz

A library lists its plans in the order they were added (the feasible planned ones, their mirror images, then each
growth round's), so the first 4,302 of the eleventh session's 9,668 are the tenth session's trkg2 library.
"""

import sys

import numpy as np

src, n, dst = sys.argv[1], int(sys.argv[2]), sys.argv[3]
d = dict(np.load(src))
np.savez_compressed(dst, **{k: v if k == "version" else v[:n] for k, v in d.items()})
print(f"wrote the first {n} of {d['action'].shape[0]} plans to {dst}")
