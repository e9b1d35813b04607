"""Pack or unpack a distilled student whose critic, target critic and normaliser are its teacher's, so that a run
directory travels as its actor alone (the device tool's carry limit).

    python docs/results/stage2/s29_student.py pack RUN PACKED      # PACKED/actor.msgpack + config.json (+ distill.json)
    python docs/results/stage2/s29_student.py unpack PACKED RUN    # RUN as it was, from PACKED and the teacher
    python docs/results/stage2/s29_student.py pack-actor RUN PACKED  # a QPG fine-tune's actor (its critic dropped)

``pack`` refuses a run whose critic, target critic or normaliser differ from its teacher's; ``unpack`` checks that
the rebuilt policy.msgpack reads back as the packed actor. ``pack-actor`` keeps the actor of a fine-tune whose
critic trained on (a DAgger or QPG run of ``train.visual``, its teacher its ``teacher_from`` or ``critic_from``):
unpacked, it has the teacher's critic, target critic and normaliser instead of its own, which is what a next
warm-started fine-tune reads anyway (``--critic-from``); ``config.json`` records that under ``packed``.
"""

import json
import os
import shutil
import sys

import flax
import jax
import numpy as np

from mjx_gap.policy import ActorSpec, load_policy
from mjx_gap.rundir import load_config, save_policy_run


def _same(a, b) -> bool:
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def _teacher(run: str) -> str:
    with open(os.path.join(run, "config.json")) as f:
        meta = json.load(f)
    if "distillation" in meta:
        return meta["distillation"]["teacher"]
    teacher = meta["config"].get("teacher_from") or meta["config"].get("critic_from")
    if not teacher:
        sys.exit(f"{run}: names no teacher (distillation, teacher_from or critic_from)")
    return teacher


def pack(run: str, packed: str, actor_only: bool = False):
    _, actor, stats, critic, target = load_policy(run)
    teacher = _teacher(run)
    _, _, t_stats, t_critic, t_target = load_policy(teacher)
    if not actor_only and not (_same(stats, t_stats) and _same(critic, t_critic) and _same(target, t_target)):
        sys.exit(
            f"{run}: critic, target critic or normaliser differ from the teacher's; not packable (pack-actor "
            "keeps the actor alone)"
        )
    os.makedirs(packed, exist_ok=True)
    with open(os.path.join(packed, "actor.msgpack"), "wb") as f:
        f.write(flax.serialization.to_bytes(jax.device_get(actor)))
    for name in ("config.json", "distill.json"):
        if os.path.exists(os.path.join(run, name)):
            shutil.copy(os.path.join(run, name), packed)
    if actor_only:
        with open(os.path.join(packed, "config.json")) as f:
            meta = json.load(f)
        meta["packed"] = {"from": run, "critic": f"{teacher}'s critic, target critic and normaliser, not the run's own"}
        with open(os.path.join(packed, "config.json"), "w") as f:
            json.dump(meta, f, indent=2)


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
    if len(sys.argv) != 4 or sys.argv[1] not in ("pack", "pack-actor", "unpack"):
        sys.exit(__doc__)
    if sys.argv[1] == "unpack":
        unpack(sys.argv[2], sys.argv[3])
    else:
        pack(sys.argv[2], sys.argv[3], actor_only=sys.argv[1] == "pack-actor")
    print(f"{sys.argv[1]}: {sys.argv[2]} -> {sys.argv[3]}")
