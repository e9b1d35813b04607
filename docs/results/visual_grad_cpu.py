"""CPU: where the visual QPG iteration's actor gradient spends its time. Times the short-horizon actor loss of the
visual actor (SPEC's two-camera masks, the `cpu` preset's recipe, pure-JAX physics), its gradient, and its gradient
with the CNN encoder's parameters stop-gradiented (what the gradient costs without the convolutions' backward pass
inside the rollout's scan), the encoder's gradient alone in one batch, and the gradient as
``visual_encoder_grad="batched"`` takes it. Prints a table; XLA's default optimisation level.

    python docs/results/visual_grad_cpu.py [--envs 16] [--horizon 16]
"""

import argparse
import dataclasses
import time

import jax
import jax.numpy as jnp

from mjx_gap.algos.qpg.train import PRESETS, trainer_parts
from mjx_gap.networks import encode_masks
from mjx_gap.policy import networks

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--envs", type=int, default=16)
ap.add_argument("--horizon", type=int, default=16)
args = ap.parse_args()

base = PRESETS["cpu"]
cfg = dataclasses.replace(
    base,
    env=dataclasses.replace(base.env, visual=True, cameras="two"),
    actor="visual",
    num_envs=args.envs,
    horizon=args.horizon,
)
parts = trainer_parts(cfg)
batched = trainer_parts(dataclasses.replace(cfg, visual_encoder_grad="batched"))["actor_gradient"]
ts = jax.jit(parts["init"])(jax.random.PRNGKey(0))
eps = jnp.zeros((args.horizon, args.envs, 4))


def loss(ap, ts, eps):
    return parts["rollout_loss"](ap, ts, eps)[0]


def encoder_stopped(ap):
    p = dict(ap["params"])
    p["encoder"] = jax.lax.stop_gradient(p["encoder"])
    return {**ap, "params": p}


masks = jnp.zeros((args.horizon * args.envs, *ts.env_state.obs["mask"].shape[1:]), jnp.bool_)
ACTOR = networks(cfg)[0].net  # the VisualActor module


def encoder_grad(ap, ts, eps):
    """The encoder's parameter gradient for as many masks as the rollout draws, in one batch outside any loop."""
    return jax.grad(lambda a: encode_masks(ACTOR, a, masks).sum())(ap)


rows = (
    ("actor loss (forward)", loss),
    ("its gradient", jax.grad(loss)),
    ("its gradient, encoder stopped", jax.grad(lambda ap, ts, eps: loss(encoder_stopped(ap), ts, eps))),
    (f"the encoder's gradient alone, {args.horizon * args.envs} masks in one batch", encoder_grad),
    ('its gradient with visual_encoder_grad="batched"', lambda ap, ts, eps: batched(ap, ts, eps)[1]),
)
print(f"visual actor loss, {args.envs} envs x h {args.horizon}, CPU ({jax.devices()[0].device_kind})")
print("| what | first call, compile included (s) | second call (s) |")
print("|---|---|---|")
results = []
for name, f in rows:
    f = jax.jit(f)
    t = time.perf_counter()
    jax.block_until_ready(f(ts.actor_params, ts, eps))
    first = time.perf_counter() - t
    t = time.perf_counter()
    results.append(jax.block_until_ready(f(ts.actor_params, ts, eps)))
    print(f"| {name} | {first:.1f} | {time.perf_counter() - t:.2f} |")
rel = jax.tree.map(lambda a, b: float(jnp.abs(a - b).max() / (jnp.abs(a).max() + 1e-30)), results[1], results[4])
print(
    f"batched against scan: largest difference of a parameter array's gradient, relative to its largest entry: "
    f"{max(jax.tree.leaves(rel)):.1e}"
)
