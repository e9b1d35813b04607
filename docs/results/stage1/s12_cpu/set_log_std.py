"""Copy a run directory's config and policy with the actor's log σ set to one value (fine-tune with less noise).

python docs/results/stage1/s12_cpu/set_log_std.py runs/s11/critic_track2 runs/s12/clone_ls35 -3.5
"""

import os
import shutil
import sys

import flax.serialization
import numpy as np

src, dst, value = sys.argv[1], sys.argv[2], float(sys.argv[3])
os.makedirs(dst, exist_ok=True)
shutil.copy(os.path.join(src, "config.json"), dst)
with open(os.path.join(src, "policy.msgpack"), "rb") as f:
    raw = flax.serialization.msgpack_restore(f.read())
ls = raw["actor_params"]["params"]["log_std"]
raw["actor_params"]["params"]["log_std"] = np.full_like(ls, value)
with open(os.path.join(dst, "policy.msgpack"), "wb") as f:
    f.write(flax.serialization.msgpack_serialize(raw))
