"""Run directories: config.json in and out, atomic file writes, the CSV and TensorBoard logs, and the checks that
refuse a directory written by another algorithm or version."""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import os

import flax.serialization
import jax
import jax.numpy as jnp

from mjx_gap import groups
from mjx_gap.config import GROUPS, QPGConfig
from mjx_gap.env import FIRST_TASK, EnvConfig, RewardConfig
from mjx_gap.plant import PlantParams


def config_to_dict(cfg) -> dict:
    return dataclasses.asdict(cfg)


def _tuples(d: dict) -> dict:
    return {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}


def env_config_from_dict(d: dict) -> EnvConfig:
    """The EnvConfig of a config.json (lists back to tuples; the reward's fields may be written flat)."""
    env = _tuples(groups.nest(EnvConfig, d))
    env["params"] = PlantParams(**env["params"])
    env.setdefault("miss_terminates", False)  # written before the option existed: those runs trained without it
    # written before SPEC's revision: the first task
    env.setdefault("collision_terminates", FIRST_TASK["collision_terminates"])
    reward = _tuples(env.pop("reward", {}))
    reward.setdefault("w_clear", FIRST_TASK["w_clear"])
    return EnvConfig(reward=RewardConfig(**reward), **env)


def nest(d: dict) -> dict:
    """A config dict with the sub-configs' fields written flat (config.json before the sub-configs existed) moved
    into their groups, the environment's too; a nested dict comes back unchanged."""
    d = groups.nest(QPGConfig, d)
    if "env" in d:
        d["env"] = groups.nest(EnvConfig, d["env"])
    return d


def config_from_dict(d: dict) -> QPGConfig:
    d = nest(d)
    subs = {g: cls(**_tuples(d.pop(g, {}))) for g, cls in GROUPS.items()}
    return QPGConfig(env=env_config_from_dict(d.pop("env")), **subs, **_tuples(d))


def atomic_write(path: str, data: bytes):
    tmp = path + ".tmp"
    with open(tmp, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


def save_policy_run(
    out_dir: str, cfg: QPGConfig, actor_params, obs_stats, critic_params, target_params, meta: dict | None = None
):
    """Write a run directory without a training state (a fitted actor: behaviour cloning):
    policy.msgpack (actor, critic, target critic, normaliser; iteration 0) and config.json (``cfg`` and ``meta``),
    each atomically; ``load_policy``, ``train.evaluate`` and ``init_from`` accept it."""
    os.makedirs(out_dir, exist_ok=True)
    policy = dict(
        actor_params=actor_params,
        critic_params=critic_params,
        target_params=target_params,
        obs_stats=obs_stats,
        iteration=jnp.zeros((), jnp.int32),
    )
    atomic_write(os.path.join(out_dir, "policy.msgpack"), flax.serialization.to_bytes(jax.device_get(policy)))
    data = dict(config=config_to_dict(cfg), **(meta or {}))
    atomic_write(os.path.join(out_dir, "config.json"), json.dumps(data, indent=2).encode())


def run_algo(run_dir: str) -> str | None:
    """The ``algo`` a run directory's config.json names ("ppo", "readout"; None for QPG, BPTT and cloning runs, or
    where there is no config.json)."""
    path = os.path.join(run_dir, "config.json")
    if not os.path.exists(path):
        return None
    try:
        with open(path) as f:
            return json.load(f).get("algo")
    except (json.JSONDecodeError, AttributeError):  # not a config: load_config names the problem
        return None


# Options of routes that no committed result uses, removed: a config.json that names one at the value that left it off
# loads as before; any other value is refused (the run cannot be repeated by this version).
RETIRED = dict(
    actor_optimizer="adam",
    actor_warmup=0,
    bc_demos=[],
    bc_weight=0.0,
    bc_batch=4096,
    bc_decay=0,
    teacher_from="",
    teacher_weight=0.0,
    qpg_weight=1.0,
    imitation_epochs=0,
    imitation_minibatches=1,
    update_normaliser=True,
    eval_same_episodes=False,
    reset_each_iteration=False,
    value_grad_state_only=True,
    visual_remat=True,
)
RETIRED_ENV = dict(margin_neg_width=1.0)  # EnvConfig's retired options, likewise


def load_config(ckpt_dir: str) -> QPGConfig:
    path = os.path.join(ckpt_dir, "config.json")
    if not os.path.exists(path):
        raise FileNotFoundError(f"no config.json in {ckpt_dir!r}: not a checkpoint directory")
    try:
        with open(path) as f:
            d = json.load(f)["config"]
    except (json.JSONDecodeError, KeyError, TypeError) as e:
        raise ValueError(f"{path} is not a training config ({type(e).__name__}: {e})") from None
    for where, retired, prefix in ((d, RETIRED, ""), (d.get("env", {}), RETIRED_ENV, "env.")):
        for k, inert in retired.items():  # options this version no longer has: harmless where they were off
            if k in where:
                if where[k] != inert:
                    raise ValueError(
                        f"{path} was trained with {prefix}{k}={where[k]!r}, an option this version no longer has"
                    )
                del where[k]
    d = nest(d)
    unknown = sorted(set(d) - {f.name for f in dataclasses.fields(QPGConfig)})
    for group, cls in GROUPS.items():
        unknown += sorted(f"{group}.{k}" for k in set(d.get(group, {})) - set(cls.__dataclass_fields__))
    env = d.get("env", {})
    unknown += sorted(f"env.{k}" for k in set(env) - {f.name for f in dataclasses.fields(EnvConfig)})
    unknown += sorted(f"env.reward.{k}" for k in set(env.get("reward", {})) - set(RewardConfig.__dataclass_fields__))
    if unknown:
        raise ValueError(
            f"{path} has fields this version does not know ({', '.join(unknown)}): written by another "
            "version or algorithm"
        )
    return config_from_dict(d)


def tensorboard_writer(out_dir: str, log):
    """A tensorboardX SummaryWriter on <out_dir>/tb, or None (with a note) if tensorboardX is missing."""
    try:
        from tensorboardX import SummaryWriter
    except ImportError:
        log("note: tensorboardX is not installed; metrics go to the CSVs only")
        return None
    return SummaryWriter(os.path.join(out_dir, "tb"))


def best_success(eval_csv: str) -> float:
    """The highest success among the periodic evaluations in ``eval_csv`` (-1 without any)."""
    if not os.path.exists(eval_csv):
        return -1.0
    with open(eval_csv, newline="") as f:
        return max((float(r["success"]) for r in csv.DictReader(f) if r.get("success")), default=-1.0)


def drop_rows_after(path: str, iteration: int):
    """Rewrite the CSV file ``path`` (atomically) without its rows of iterations after ``iteration``."""
    if not os.path.exists(path):
        return
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows or "iteration" not in rows[0]:
        return
    col = rows[0].index("iteration")
    kept = [rows[0]] + [r for r in rows[1:] if r and r[col] and int(float(r[col])) <= iteration]
    if len(kept) == len(rows):
        return
    buf = io.StringIO()
    csv.writer(buf).writerows(kept)
    atomic_write(path, buf.getvalue().encode())


def append_csv_row(path: str, row: dict):
    """Append ``row`` to a CSV file, writing the header for a new file; an existing file keeps its columns (a run
    resumed by a newer version of the code does not shift them: new keys are dropped, missing ones left empty)."""
    with open(path, "a", newline="") as f:
        csv_writer(f, path, row).writerow(row)


def csv_writer(f, path: str, row: dict) -> csv.DictWriter:
    """A DictWriter on ``f`` (``path`` opened for appending) with the columns of the existing file, or those of
    ``row`` for a new file, whose header it then writes."""
    if f.tell() > 0:
        with open(path, newline="") as g:
            fields = next(csv.reader(g))
        return csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
    w = csv.DictWriter(f, fieldnames=list(row), extrasaction="ignore")
    w.writeheader()
    return w


def tb_scalars(tb, prefix: str, row: dict, step: int, flush: bool = False):
    """Write the finite numeric entries of a CSV row as TensorBoard scalars (a metric that is undefined at this
    step, e.g. the time to pass when nothing passed, is NaN in the CSV and absent from the events)."""
    if tb is None:
        return
    for k, v in row.items():
        try:
            v = float(v)
        except (TypeError, ValueError):
            continue
        if k != "iteration" and math.isfinite(v):
            tb.add_scalar(f"{prefix}/{k}", v, step)
    if flush:
        tb.flush()
