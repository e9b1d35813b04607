"""Pack or unpack a distilled student whose critic, target critic and normaliser are its teacher's, so that a run
directory travels as its actor alone (the device tool's carry limit).

    python docs/results/stage2/s29_student.py pack RUN PACKED      # PACKED/actor.msgpack + config.json (+ distill.json)
    python docs/results/stage2/s29_student.py unpack PACKED RUN    # RUN as it was, from PACKED and the teacher

``pack`` refuses a run whose critic, target critic or normaliser differ from its teacher's; ``unpack`` checks that
the rebuilt policy.msgpack reads back as the packed actor.
"""

import json
import os
import shutil
import sys

import flax
import jax
import numpy as np

from mjx_gap.algos.qpg.train import ActorSpec, load_config, load_policy, save_policy_run


def _same(a, b) -> bool:
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def _teacher(run: str) -> str:
    with open(os.path.join(run, "config.json")) as f:
        return json.load(f)["distillation"]["teacher"]


def pack(run: str, packed: str):
    _, actor, stats, critic, target = load_policy(run)
    _, _, t_stats, t_critic, t_target = load_policy(_teacher(run))
    if not (_same(stats, t_stats) and _same(critic, t_critic) and _same(target, t_target)):
        sys.exit(f"{run}: critic, target critic or normaliser differ from the teacher's; not packable")
    os.makedirs(packed, exist_ok=True)
    with open(os.path.join(packed, "actor.msgpack"), "wb") as f:
        f.write(flax.serialization.to_bytes(jax.device_get(actor)))
    for name in ("config.json", "distill.json"):
        if os.path.exists(os.path.join(run, name)):
            shutil.copy(os.path.join(run, name), packed)


def unpack(packed: str, run: str):
    cfg = load_config(packed)
    with open(os.path.join(packed, "config.json")) as f:
        meta = {k: v for k, v in json.load(f).items() if k != "config"}
    _, _, t_stats, t_critic, t_target = load_policy(_teacher(packed))
    template = ActorSpec(cfg).init(jax.random.PRNGKey(0))
    with open(os.path.join(packed, "actor.msgpack"), "rb") as f:
        actor = flax.serialization.from_bytes(template, f.read())
    save_policy_run(run, cfg, actor, t_stats, t_critic, t_target, meta)
    if os.path.exists(os.path.join(packed, "distill.json")):
        shutil.copy(os.path.join(packed, "distill.json"), run)
    if not _same(load_policy(run)[1], actor):
        sys.exit(f"{run}: the rebuilt actor does not read back as packed")


if __name__ == "__main__":
    if len(sys.argv) != 4 or sys.argv[1] not in ("pack", "unpack"):
        sys.exit(__doc__)
    (pack if sys.argv[1] == "pack" else unpack)(sys.argv[2], sys.argv[3])
    print(f"{sys.argv[1]}ed {sys.argv[2]} -> {sys.argv[3]}")
