"""Behaviour-clone the privileged expert from trajectory-optimised demonstrations (a warm start for QPG).

    python -m train.bc --plans docs/results/feasibility/mjx_400.json --starts 1024 [--seed 0] [--iters 300]
        [--init-from pretrained/expert_first] [--updates 3000] [--demos-out DEMOS.npz] --out runs/bc
    python -m train.bc --demos DEMOS.npz [DEMOS2.npz ...] --out runs/bc        # fit recorded demonstrations
    python -m train.bc --dagger runs/bc --starts 1024 --demos DEMOS.npz --demos-out DAGGER.npz --out runs/bc2

``--dagger RUN`` is one DAgger round with the planner as the teacher (``demos.collect_dagger``): RUN's policy is
flown from the starts and stopped at a random step of its first second; plans start from the states it reached
(initialised with its own actions), and the clone is fitted to those demonstrations and any ``--demos`` together.

Plans from ``--starts`` starts of SPEC's reset distribution (``mjx_gap.algos.bc.demos``: each from the nominal sweep's
plan for the nearest |roll|, optimised at once through the pure-JAX full model, then replayed with ``--physics``,
MJX by default), keeps those that pass cleanly, and fits the actor of ``--init-from`` to them
(``mjx_gap.algos.bc.train``). The output is a QPG run directory: evaluate it with ``python -m train.evaluate
--checkpoint runs/bc``.
``--track`` clones closed-loop teachers instead of the open-loop plans (``mjx_gap.algos.bc.tracking``: LQR
tracking of each feasible plan, then LQR hover at the goal): DART flights of the teachers with action noise, then
``--track-rounds`` DAgger rounds in which the clone flies and the teachers label (``bc.train.dagger_tracked``);
``--track-dagger-from RUN`` adds one such round flown by an existing clone to the first fit.
``--track-seed-policy RUN N`` makes plans without a planner: RUN's policy flies N new starts and its successful
flights become plans (``demos.library_from_policy``; not mirrored), grown, written to a library file and cloned like
any (``--batch-size`` sets the fit's steps per update).
Stored ``--demos`` need ``--demos-seeds`` (the ``--seed`` each was collected with) so that their starts can be drawn
again; plans from ``--starts`` use ``--seed``.

``--tail-policy RUN`` flies RUN after each plan to the end of the episode (whole-episode demonstrations, goal held);
``--rerecord`` adds such tails to one stored file of reset demonstrations (same ``--seed``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, help="run directory to write (config.json, policy.msgpack, bc.json)")
    ap.add_argument("--init-from", default="pretrained/expert_first", help="QPG run the clone starts from")
    ap.add_argument("--plans", default=None, help="JSON of a nominal feasibility sweep (feasibility --out)")
    ap.add_argument("--starts", type=int, default=0, help="plan from this many starts (needs --plans)")
    ap.add_argument("--demos", nargs="+", default=None, help="fit these recorded demonstrations (.npz), too")
    ap.add_argument(
        "--dagger",
        default=None,
        metavar="RUN_DIR",
        help="--starts plan from states RUN_DIR's policy visits (a DAgger round) instead of resets",
    )
    ap.add_argument("--demos-out", default=None, help="also write the new demonstrations here (.npz)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the starts and of the fit")
    ap.add_argument("--iters", type=int, default=300, help="Adam iterations per plan")
    ap.add_argument("--steps", type=int, default=200, help="plan length in control steps")
    ap.add_argument("--chunk", type=int, default=1024, help="plans optimised (with --track: flights flown) at once")
    ap.add_argument("--physics", choices=("mjx", "jax"), default="mjx", help="physics of the replays")
    ap.add_argument("--updates", type=int, default=3000, help="Adam updates of the fit")
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--batch-size", type=int, default=4096, help="demonstration steps per update of the fit")
    ap.add_argument("--keep-normaliser", action="store_true", help="keep --init-from's observation normaliser")
    ap.add_argument(
        "--w-yaw-rate",
        type=float,
        default=1.0,
        help="plans' yaw-rate penalty (0: as the feasibility tool, free to spin about z)",
    )
    ap.add_argument(
        "--tail-policy",
        default=None,
        metavar="RUN_DIR",
        help="after each plan fly this policy to the end of the episode (it teaches holding the goal)",
    )
    ap.add_argument(
        "--rerecord",
        action="store_true",
        help="record the --demos (collected from resets with this --seed) again, with the tail",
    )
    ap.add_argument(
        "--track",
        action="store_true",
        help="clone the plans' LQR teachers (DART flights, then DAgger rounds) instead of the plans",
    )
    ap.add_argument(
        "--demos-seeds",
        type=int,
        nargs="+",
        default=None,
        help="with --track: the --seed each --demos file was collected with (one per file)",
    )
    ap.add_argument("--track-rounds", type=int, default=2, help="with --track: DAgger rounds after the DART round")
    ap.add_argument("--track-rollouts", type=int, default=8, help="with --track: noisy teacher flights per plan")
    ap.add_argument("--track-noise", type=float, default=0.1, help="with --track: action noise std of those flights")
    ap.add_argument(
        "--track-beta",
        type=float,
        default=0.0,
        help="with --track: in DAgger rounds, the teacher flies each step with this probability",
    )
    ap.add_argument(
        "--track-radius",
        type=float,
        default=float("inf"),
        help="with --track: in DAgger rounds, label only states this close [m] to the plan or goal",
    )
    ap.add_argument(
        "--track-dagger-from",
        default=None,
        metavar="RUN_DIR",
        help="with --track: round 0 also fits the teachers' labels of states this policy reaches "
        "(a DAgger round from an existing clone)",
    )
    ap.add_argument(
        "--track-mirror",
        action="store_true",
        help="with --track: also teach every plan reflected through the gate's x-z plane (twice the teachers)",
    )
    ap.add_argument(
        "--track-grow",
        type=int,
        nargs="+",
        default=(),
        metavar="N",
        help="with --track: fly the nearest plan's teacher from N new starts; successful flights become "
        "plans (several N: successive rounds, each from the library so far)",
    )
    ap.add_argument(
        "--track-library",
        nargs="+",
        default=(),
        metavar="PATH",
        help="with --track: start from these plan libraries (--track-library-out files) as well",
    )
    ap.add_argument(
        "--track-seed-policy",
        nargs=2,
        default=None,
        metavar=("RUN_DIR", "N"),
        help="with --track: RUN_DIR's privileged policy flies N new starts; its successful flights become "
        "plans (a library without a planner)",
    )
    ap.add_argument(
        "--track-oversample",
        nargs=2,
        type=float,
        default=None,
        metavar=("DEG", "K"),
        help="with --track: plans whose gate |roll| >= DEG appear K times (K x their flights in the fit)",
    )
    ap.add_argument(
        "--track-library-out",
        default=None,
        metavar="PATH",
        help="with --track: write the plan library (after mirroring and growth, before the fit) here",
    )
    ap.add_argument(
        "--hidden",
        type=int,
        nargs="+",
        default=(),
        help="layer sizes of the clone (other than --init-from's: fresh actor and critic)",
    )
    ap.add_argument(
        "--widen",
        action="store_true",
        help="with --hidden a whole multiple of --init-from's sizes: widen its networks to the same "
        "functions instead of starting afresh",
    )
    a = ap.parse_args(argv)
    if a.batch_size < 1:
        ap.error(f"--batch-size must be >= 1, not {a.batch_size}")
    if a.widen and not a.hidden:
        ap.error("--widen needs --hidden (the new layer sizes)")
    if a.tail_policy and not os.path.exists(os.path.join(a.tail_policy, "policy.msgpack")):
        ap.error(f"--tail-policy {a.tail_policy!r}: no policy.msgpack there (not a run directory)")
    if a.rerecord and not (a.demos and a.tail_policy and len(a.demos) == 1 and not a.starts):
        ap.error("--rerecord needs one --demos file, --tail-policy and no --starts")
    if (a.track_library or a.track_library_out) and not a.track:
        ap.error("--track-library and --track-library-out go with --track")
    if a.track_seed_policy and not (
        a.track
        and a.track_seed_policy[1].isdigit()
        and int(a.track_seed_policy[1]) >= 1
        and os.path.exists(os.path.join(a.track_seed_policy[0], "policy.msgpack"))
    ):
        ap.error(
            f"--track-seed-policy RUN_DIR N: needs --track, a run directory with policy.msgpack and a whole N >= 1, "
            f"not {a.track_seed_policy}"
        )
    if a.track_oversample and not a.track:
        ap.error("--track-oversample goes with --track")
    if a.track_oversample and not (
        0 <= a.track_oversample[0] <= 90
        and a.track_oversample[1] >= 1
        and a.track_oversample[1] == int(a.track_oversample[1])
    ):
        ap.error(f"--track-oversample DEG K: DEG in [0, 90] and K a whole number >= 1, not {a.track_oversample}")
    if a.demos is None and a.starts <= 0 and not a.track_library and not a.track_seed_policy:
        ap.error("give --starts N (with --plans or --dagger) and/or --demos FILE.npz ...")
    if a.track and (a.dagger or a.rerecord):
        ap.error("--track plans from resets: it does not combine with --dagger or --rerecord")
    if a.track and a.demos and (a.demos_seeds is None or len(a.demos_seeds) != len(a.demos)):
        ap.error("--track with --demos needs --demos-seeds, one seed per file")
    if a.track and (
        a.track_rounds < 0 or a.track_rollouts < 1 or a.track_noise < 0 or min(a.track_grow, default=1) < 1
    ):
        ap.error("need --track-rounds >= 0, --track-rollouts >= 1, --track-noise >= 0 and --track-grow N >= 1")
    if a.track_dagger_from and not (a.track and os.path.exists(os.path.join(a.track_dagger_from, "policy.msgpack"))):
        ap.error(f"--track-dagger-from {a.track_dagger_from!r}: needs --track and a run directory with policy.msgpack")
    if a.dagger and not os.path.exists(os.path.join(a.dagger, "policy.msgpack")):
        ap.error(f"--dagger {a.dagger!r}: no policy.msgpack there (not a run directory)")
    if a.starts and not a.dagger and not (a.plans and os.path.exists(a.plans)):
        ap.error(f"--starts needs --plans, the JSON of a nominal feasibility sweep (got {a.plans!r})")
    for flag, paths in (("--demos", a.demos or ()), ("--track-library", a.track_library)):
        for p in paths:
            if not os.path.exists(p):
                ap.error(f"{flag}: no file {p!r}")
    if not os.path.exists(os.path.join(a.init_from, "policy.msgpack")):
        ap.error(f"--init-from {a.init_from!r}: no policy.msgpack there (not a run directory)")
    for path in (a.out, a.demos_out, a.track_library_out):
        if path and not os.path.isdir(os.path.dirname(os.path.abspath(path))):
            ap.error(f"folder {os.path.dirname(os.path.abspath(path))!r} does not exist")

    import jax
    import numpy as np

    from mjx_gap.algos.bc.demos import collect, collect_dagger, merge, rerecord
    from mjx_gap.algos.bc.train import BCConfig, fit, save_run
    from mjx_gap.env import full_distribution
    from mjx_gap.rundir import load_config

    parts, source = [], {}
    env_cfg = dataclasses.replace(full_distribution(load_config(a.init_from).env), physics=a.physics)
    tail = env_cfg.episode_steps - a.steps if a.tail_policy else 0
    if a.tail_policy and tail <= 0:
        ap.error(f"--tail-policy: the plans ({a.steps} steps) already fill the episode ({env_cfg.episode_steps})")
    if a.demos:
        parts += [dict(np.load(p)) for p in a.demos]
        source["files"] = a.demos
    if a.rerecord:
        t0 = time.time()
        print(f"recording {a.demos[0]} again with {tail} steps of {a.tail_policy} after each plan", flush=True)
        parts = [rerecord(env_cfg, parts[0], jax.random.PRNGKey(a.seed), a.tail_policy, tail, a.chunk)]
        source.update(
            rerecorded=True,
            seed=a.seed,
            tail_policy=a.tail_policy,
            tail_steps=tail,
            physics=a.physics,
            seconds=round(time.time() - t0, 1),
        )
        if a.demos_out:
            _save_npz(a.demos_out, parts[0])
    if a.starts:
        t0 = time.time()
        origin = f"states flown by {a.dagger}" if a.dagger else "resets"
        print(
            f"planning from {a.starts} {origin} ({a.steps} steps, {a.iters} iterations, chunks of {a.chunk}); "
            f"replays with {a.physics} physics",
            flush=True,
        )
        key = jax.random.PRNGKey(a.seed)
        if a.dagger:
            new = collect_dagger(
                env_cfg,
                key,
                a.starts,
                a.dagger,
                a.steps,
                5,
                a.iters,
                chunk=a.chunk,
                tail_policy=a.tail_policy,
                tail_steps=tail,
                w_yaw_rate=a.w_yaw_rate,
            )
        else:
            with open(a.plans) as f:
                new = collect(
                    env_cfg,
                    key,
                    a.starts,
                    json.load(f)["results"],
                    a.steps,
                    5,
                    a.iters,
                    chunk=a.chunk,
                    tail_policy=a.tail_policy,
                    tail_steps=tail,
                    w_yaw_rate=a.w_yaw_rate,
                )
        source.update(
            plans=a.plans,
            dagger=a.dagger,
            w_yaw_rate=a.w_yaw_rate,
            starts=a.starts,
            seed=a.seed,
            iters=a.iters,
            steps=a.steps,
            physics=a.physics,
            seconds=round(time.time() - t0, 1),
            new_feasible=int(new["feasible"].sum()),
        )
        print(f"{int(new['feasible'].sum())}/{a.starts} new plans pass cleanly ({time.time() - t0:.0f} s)")
        if a.demos_out:
            _save_npz(a.demos_out, new)
        parts.append(new)
    if a.track:
        seeds = list(a.demos_seeds or ()) + ([a.seed] if a.starts else [])
        return _track(a, env_cfg, parts, seeds, source)
    demos = merge(parts)
    feas = demos["feasible"]
    rolls = np.abs(demos["gate_roll_deg"])
    by_bin = {
        f"{lo}-{lo + 15}": float(feas[(rolls >= lo) & (rolls < lo + 15)].mean())
        if ((rolls >= lo) & (rolls < lo + 15)).any()
        else None
        for lo in range(0, 90, 15)
    }
    summary = dict(
        source,
        plans_total=int(feas.size),
        feasible=int(feas.sum()),
        feasible_by_roll=by_bin,
        clean=int(demos["clean"].sum()),
        collision=int(demos["collision"].sum()),
    )
    print(
        f"{int(feas.sum())}/{feas.size} plans pass cleanly; by |gate roll|: "
        + ", ".join(f"{k}°: {v:.2f}" for k, v in by_bin.items() if v is not None)
    )
    cfg = BCConfig(
        init_from=a.init_from,
        updates=a.updates,
        lr=a.lr,
        refit_normaliser=not a.keep_normaliser,
        hidden=tuple(a.hidden),
        widen=a.widen,
        seed=a.seed,
        batch_size=a.batch_size,
    )
    out = fit(cfg, demos)
    save_run(a.out, cfg, *out, summary=summary)
    print(f"wrote {a.out} (evaluate: python -m train.evaluate --checkpoint {a.out})")
    return 0


def _track(a, env_cfg, parts, seeds, source):
    """``--track``: the LQR teachers of every feasible plan of ``parts`` (each collected from resets with its seed)."""
    import jax
    import numpy as np

    from mjx_gap.algos.bc.demos import (
        grow_library,
        library_from_policy,
        load_library,
        mirrored,
        oversampled,
        problems_of,
        save_library,
        trackers_of,
    )
    from mjx_gap.algos.bc.tracking import TrackingConfig
    from mjx_gap.algos.bc.train import BCConfig, dagger_tracked

    t0, tcfg, problems = time.time(), TrackingConfig(), []
    for d, seed in zip(parts, seeds):
        gates, starts, goals = problems_of(env_cfg, d, jax.random.PRNGKey(seed))
        keep = np.flatnonzero(d["feasible"])
        take = lambda t, keep=keep: jax.tree.map(lambda x: x[keep], t)  # noqa: E731
        problems.append((take(gates), take(starts), goals[keep], dict(action=d["action"][keep, : a.steps])))
    if a.track_mirror and problems:  # the plans' mirror images (a loaded library holds its own already)
        gates, starts, goals, sub = jax.tree.map(lambda *x: np.concatenate(x), *problems)
        mg, ms, mgo, mu = mirrored(gates, starts, goals, sub["action"])
        problems.append((mg, ms, mgo, dict(action=mu)))
    for path in a.track_library:
        lg, ls, lgo, lu = load_library(path, env_cfg)
        if lu.shape[1] != a.steps:
            raise SystemExit(f"--track-library {path}: plans of {lu.shape[1]} steps, not --steps {a.steps}")
        problems.append((lg, ls, lgo, dict(action=lu)))
        print(f"--track-library: {lgo.shape[0]} plans from {path}", flush=True)
    if a.track_seed_policy:  # the starts' key is apart from the growth rounds' (seed + 2 + i) and the fit's
        run, m = a.track_seed_policy[0], int(a.track_seed_policy[1])
        key = jax.random.fold_in(jax.random.PRNGKey(a.seed), SEED_POLICY_KEY)
        (pg, ps, pgo, pu), rate = library_from_policy(env_cfg, run, key, m, a.steps, chunk=a.chunk)
        problems.append((pg, ps, pgo, dict(action=pu)))
        source.update(seed_policy=run, seed_policy_starts=m, seed_policy_success=rate)
        print(
            f"--track-seed-policy: {run} flew {m} new starts, {rate:.3f} of them successfully: {pgo.shape[0]} "
            f"plans ({time.time() - t0:.0f} s)",
            flush=True,
        )
    if problems:
        gates, starts, goals, sub = jax.tree.map(lambda *x: np.concatenate(x), *problems)
    if not problems or goals.shape[0] == 0:
        raise SystemExit("--track: no feasible plan among the demonstrations")
    rates = []
    for i, m in enumerate(a.track_grow):  # each round grows the library built so far
        lib = (gates, starts, goals, sub["action"][:, : a.steps])
        (ng, ns, ngo, nu), rate = grow_library(tcfg, env_cfg, lib, jax.random.PRNGKey(a.seed + 2 + i), m, chunk=a.chunk)
        print(
            f"--track-grow: {goals.shape[0]} plans flew {m} new starts, {rate:.3f} of them successfully: "
            f"{ngo.shape[0]} new plans ({time.time() - t0:.0f} s)",
            flush=True,
        )
        gates, starts, goals, sub = jax.tree.map(
            lambda *x: np.concatenate(x), (*lib[:3], dict(action=lib[3])), (ng, ns, ngo, dict(action=nu))
        )
        rates.append(rate)
    if a.track_grow:
        source.update(grow=a.track_grow, grow_success=rates)
    if a.track_library:
        source.update(libraries=list(a.track_library))
    if a.track_library_out:
        save_library(a.track_library_out, (gates, starts, goals, sub["action"][:, : a.steps]))
        print(f"wrote the library of {goals.shape[0]} plans to {a.track_library_out}", flush=True)
    if a.track_oversample:
        deg, k = a.track_oversample
        n = goals.shape[0]
        gates, starts, goals, u = oversampled(gates, starts, goals, sub["action"][:, : a.steps], deg, int(k))
        sub = dict(action=u)
        source.update(oversample=dict(min_roll_deg=deg, times=int(k), plans=n))
        print(
            f"--track-oversample: the plans of |roll| >= {deg:g} deg x {int(k)}: {n} plans, {goals.shape[0]} teachers",
            flush=True,
        )
    teachers = trackers_of(tcfg, env_cfg, sub, gates, starts, goals, a.steps)
    print(f"--track: {goals.shape[0]} LQR teachers ({time.time() - t0:.0f} s)", flush=True)
    cfg = BCConfig(
        init_from=a.init_from,
        updates=a.updates,
        lr=a.lr,
        refit_normaliser=not a.keep_normaliser,
        hidden=tuple(a.hidden),
        widen=a.widen,
        seed=a.seed,
        batch_size=a.batch_size,
    )
    _, history = dagger_tracked(
        cfg,
        env_cfg,
        teachers,
        gates,
        starts,
        goals,
        jax.random.PRNGKey(a.seed + 1),
        a.out,
        a.track_rounds,
        a.track_rollouts,
        a.track_noise,
        beta=a.track_beta,
        radius=a.track_radius,
        chunk=a.chunk,
        dagger_from=a.track_dagger_from,
    )
    summary = dict(
        source,
        teachers=int(goals.shape[0]),
        tracking=dataclasses.asdict(tcfg),
        rounds=a.track_rounds,
        rollouts=a.track_rollouts,
        noise=a.track_noise,
        beta=a.track_beta,
        mirror=a.track_mirror,
        radius=a.track_radius if a.track_radius < float("inf") else None,
        history=history,
        dagger_from=a.track_dagger_from,
        seconds=round(time.time() - t0, 1),
    )
    with open(os.path.join(a.out, "track.json"), "w") as f:
        json.dump(summary, f, indent=2)
    print(f"wrote {a.out} (evaluate: python -m train.evaluate --checkpoint {a.out})")
    return 0


SEED_POLICY_KEY = 5003
"""``--track-seed-policy``'s starts are drawn with ``fold_in(PRNGKey(--seed), SEED_POLICY_KEY)``."""


def _save_npz(path: str, arrays: dict):
    from mjx_gap.algos.bc.demos import save_npz

    save_npz(path, arrays)
    print(f"wrote {path}")


if __name__ == "__main__":
    sys.exit(main())
