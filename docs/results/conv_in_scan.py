"""CPU: the time of a convolution's gradient inside a ``lax.scan`` at XLA backend optimisation levels, against the
same gradient outside a loop. Prints a table; ``XLA_FLAGS`` is set here, before JAX starts, from ``--level``.

    python docs/results/conv_in_scan.py --level 0   # the tests' level (tests/conftest.py)
    python docs/results/conv_in_scan.py --level 1
    python docs/results/conv_in_scan.py --level 3   # XLA's default

The three layers of SPEC §10's CNN on a batch of 4 forward-camera masks (84 x 150), 4 scan steps."""

import argparse
import os
import time

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--level", type=int, default=0, help="--xla_backend_optimization_level")
args = ap.parse_args()
os.environ["XLA_FLAGS"] = f"--xla_backend_optimization_level={args.level} --xla_llvm_disable_expensive_passes=true"

import flax.linen as nn  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402


def seconds(f, *a, repeats=3):
    f = jax.jit(f)
    jax.block_until_ready(f(*a))
    t = time.perf_counter()
    for _ in range(repeats):
        jax.block_until_ready(f(*a))
    return (time.perf_counter() - t) / repeats


print(
    "| layer (filters, kernel, stride) | input | level | grad w.r.t. | one, outside a loop (s) | four, in a 4-step scan (s) |"
)
print("|---|---|---|---|---|---|")
for feat, k, s, shape in ((32, 8, 4, (84, 150, 1)), (64, 4, 2, (20, 36, 32)), (64, 3, 1, (9, 17, 64))):
    x = jnp.ones((4, *shape))
    conv = nn.Conv(feat, (k, k), strides=(s, s), padding="VALID")
    p = conv.init(jax.random.PRNGKey(0), x)

    def plain(p, x, conv=conv):
        return conv.apply(p, x).sum()

    def scanned(p, x, conv=conv):
        return jax.lax.scan(lambda c, _: (c, conv.apply(p, x).sum()), 0.0, None, length=4)[1].sum() / 4

    for wrt, name in ((0, "weights"), (1, "input")):
        a = seconds(jax.grad(plain, wrt), p, x)
        b = seconds(jax.grad(scanned, wrt), p, x)
        print(f"| {feat}, {k}, {s} | {shape} | {args.level} | {name} | {a:.4f} | {b:.4f} |")
