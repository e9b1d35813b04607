"""Flax networks (SPEC §10): expert actor, critic, observation normaliser."""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mjx_gap.render import mask_moments


class MLP(nn.Module):
    """Hidden layers with ELU (and optional LayerNorm), linear output."""

    hidden: Sequence[int] = (256, 256, 256)
    out: int = 1
    layer_norm: bool = True
    out_scale: float = 1.0
    out_bias: Sequence[float] | None = None

    @nn.compact
    def __call__(self, x):
        for h in self.hidden:
            x = nn.Dense(h)(x)
            if self.layer_norm:
                x = nn.LayerNorm()(x)
            x = nn.elu(x)
        bias = self.out_bias
        bias_init = nn.initializers.zeros if bias is None else (lambda *_: jnp.asarray(bias, jnp.float32))
        kernel_init = nn.initializers.variance_scaling(self.out_scale**2, "fan_in", "truncated_normal")
        return nn.Dense(self.out, kernel_init=kernel_init, bias_init=bias_init)(x)


def widen_mlp(params: dict, hidden: Sequence[int], key, noise: float = 0.0) -> dict:
    """``MLP`` parameters widened to the layer sizes ``hidden`` with the same function (Net2WiderNet).

    Layer i of width n_i becomes k_i · n_i wide (each k_i a whole number): every unit is copied k_i times, and the
    next layer's weights from the copies are divided by k_i. Copying every unit the same number of times keeps a
    LayerNorm's mean and variance, so the widened network computes the same output. Copies would stay identical under
    gradient descent; ``noise`` > 0 adds Gaussian noise of that size relative to each kernel's standard deviation
    to break the symmetry (the function then changes by about as much). ``params`` is the MLP's dict (Dense_0 …
    Dense_L, optional LayerNorm_i); raises ValueError for another depth or a width that is not a whole multiple."""
    old = [int(params[f"Dense_{i}"]["bias"].shape[0]) for i in range(len(hidden))]
    if f"Dense_{len(hidden)}" not in params or f"Dense_{len(hidden) + 1}" in params:
        raise ValueError(f"widen_mlp: {len(hidden)} hidden layers asked for, the parameters have another depth")
    if any(h % n for h, n in zip(hidden, old)):
        raise ValueError(f"widen_mlp: each new width must be a whole multiple of the old one ({old} -> {list(hidden)})")
    ks = [h // n for h, n in zip(hidden, old)]
    out, keys = {}, jax.random.split(key, len(hidden) + 1)
    for i in range(len(hidden) + 1):
        d = {k: np.asarray(v) for k, v in params[f"Dense_{i}"].items()}
        kin = ks[i - 1] if i > 0 else 1
        kernel = np.tile(d["kernel"], (kin, 1)) / kin
        bias = d["bias"]
        if i < len(hidden):
            kernel, bias = np.tile(kernel, (1, ks[i])), np.tile(bias, ks[i])
            if f"LayerNorm_{i}" in params:
                out[f"LayerNorm_{i}"] = {k: jnp.tile(v, ks[i]) for k, v in params[f"LayerNorm_{i}"].items()}
        if noise > 0:
            kernel = kernel + noise * kernel.std() * np.asarray(jax.random.normal(keys[i], kernel.shape))
        out[f"Dense_{i}"] = dict(kernel=jnp.asarray(kernel, jnp.float32), bias=jnp.asarray(bias, jnp.float32))
    return out


class Actor(nn.Module):
    """Gaussian policy u = tanh(μ(o) + ε σ) with state-independent log σ (SPEC §10).

    ``mean_bias`` initialises the output bias so that the initial mean action is hover (SPEC §6)."""

    hidden: Sequence[int] = (256, 256, 256)
    mean_bias: Sequence[float] = (0.0, 0.0, 0.0, 0.0)
    log_std_init: float = -2.0
    layer_norm: bool = True

    @nn.compact
    def __call__(self, obs):
        mu = MLP(self.hidden, 4, self.layer_norm, out_scale=0.01, out_bias=self.mean_bias)(obs)
        log_std = self.param("log_std", nn.initializers.constant(self.log_std_init), (4,))
        return mu, log_std


def sample_action(mu, log_std, eps):
    """Reparameterised action: tanh(μ + ε σ). mu, eps: (..., 4)."""
    return jnp.tanh(mu + eps * jnp.exp(log_std))


class Critic(nn.Module):
    hidden: Sequence[int] = (256, 256, 256)
    layer_norm: bool = True

    @nn.compact
    def __call__(self, obs):
        return MLP(self.hidden, 1, self.layer_norm)(obs)[..., 0]


@struct.dataclass
class RunningStats:
    """Running mean and variance (parallel Welford) for observation normalisation."""

    mean: jax.Array  # (D,)
    var: jax.Array  # (D,)
    count: jax.Array  # ()

    @classmethod
    def create(cls, dim: int) -> RunningStats:
        return cls(jnp.zeros(dim), jnp.ones(dim), jnp.asarray(1e-4, jnp.float32))  # strong types: see test_qpg

    def update(self, x) -> RunningStats:
        """x: (N, D) batch of observations."""
        x = jax.lax.stop_gradient(x.reshape(-1, x.shape[-1]))
        bm, bv, bn = x.mean(0), x.var(0), x.shape[0]
        delta = bm - self.mean
        tot = self.count + bn
        mean = self.mean + delta * bn / tot
        m2 = self.var * self.count + bv * bn + delta**2 * self.count * bn / tot
        return RunningStats(mean, m2 / tot, tot)

    def normalize(self, x, clip: float = 5.0, min_std: float = 0.1):
        """(x - mean) / max(std, min_std), clipped; statistics are constants to the gradient.

        The floor on std keeps near-constant features (the quaternion's w at hover, the hover action in the
        first batches) from being amplified a hundredfold, which made early policies erratic."""
        mean, var = jax.lax.stop_gradient(self.mean), jax.lax.stop_gradient(self.var)
        return jnp.clip((x - mean) / jnp.maximum(jnp.sqrt(var), min_std), -clip, clip)


# fixed gains of render.mask_moments' 14 values per view, to order one like the rest of the GRU's input: the
# pixel fraction (about 0.006 at SPEC's starts) and the second moments (about 0.005-0.015) are raised
MOMENT_GAIN = (100.0, 1.0, 1.0, 30.0, 30.0, 30.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0)


class MaskEncoder(nn.Module):
    """SPEC §10's CNN over a (..., 84, W) mask (32/64/64 filters, kernels 8/4/3, strides 4/2/1, ELU), flattened,
    optionally projected to ``features`` values (dense + ELU). ``moments`` appends the mask's fixed image moments
    (``render.mask_moments``, 14 per camera view, times ``MOMENT_GAIN``) to the output."""

    features: int = 32
    moments: bool = False

    @nn.compact
    def __call__(self, mask):
        x = mask.astype(jnp.float32)[..., None]
        for feat, k, s in ((32, 8, 4), (64, 4, 2), (64, 3, 1)):
            x = nn.elu(nn.Conv(feat, (k, k), strides=(s, s), padding="VALID")(x))
        x = x.reshape(x.shape[:-3] + (-1,))
        if self.features:
            x = nn.elu(nn.Dense(self.features)(x))
        if self.moments:
            m = mask_moments(mask)
            x = jnp.concatenate([x, m * jnp.tile(jnp.asarray(MOMENT_GAIN), m.shape[-1] // len(MOMENT_GAIN))], -1)
        return x


class VisualActor(nn.Module):
    """Stage-2 actor (SPEC §10): CNN over the (84, W) binary mask, concat the 12 low-dim values (already
    ×10), GRU(256), 2-layer head -> (μ (4,), log σ (4,)), and the new recurrent state.

    ``features > 0`` projects the flattened CNN output (7 × 34 × 64 = 15,232 values for the two-camera mask) to
    that many values (dense + ELU) before the concatenation; ``features = 0`` feeds it to the GRU directly as
    SPEC §10 states (12 M parameters, most of them in the GRU's input weights, which a projection avoids).

    ``moments`` also feeds the GRU the mask's fixed image moments (``MaskEncoder``), values a learned encoder
    would otherwise have to find.

    ``remat`` recomputes the CNN in the backward pass instead of storing its activations (same values and
    gradients; the activations of 1,024 environments × h steps dominate the iteration's memory).

    Call with mask (..., 84, W) (bool/uint8/float), lowdim (..., 12) and carry (..., 256); or with ``features``, the
    encoder's output for the mask computed beforehand (``encode_masks``, batched over many steps at once), and then
    ``mask`` is not read (pass None)."""

    gru: int = 256
    features: int = 32
    moments: bool = False
    remat: bool = True
    head: Sequence[int] = (256, 256)
    mean_bias: Sequence[float] = (0.0, 0.0, 0.0, 0.0)
    log_std_init: float = -3.5

    @nn.compact
    def __call__(self, mask, lowdim, carry, features=None):
        if features is None:
            encoder = nn.remat(MaskEncoder) if self.remat else MaskEncoder
            features = encoder(self.features, self.moments, name="encoder")(mask)
        x = jnp.concatenate([features, lowdim], -1)
        carry, y = nn.GRUCell(self.gru)(carry, x)
        mu = MLP(self.head, 4, layer_norm=False, out_scale=0.01, out_bias=self.mean_bias)(y)
        log_std = self.param("log_std", nn.initializers.constant(self.log_std_init), (4,))
        return mu, log_std, carry


def encode_masks(actor: VisualActor, params, mask):
    """What ``actor`` (with ``params``) computes from masks (..., 84, W) before its GRU, batched over every leading
    axis: (..., features). Its recurrence does not reach the encoder, so a sequence's masks can be encoded in one
    batch and fed step by step as ``actor(None, lowdim, carry, features=...)``: one large convolution instead of one
    per step (four times faster on CPU for 16 windows of 32 steps, forward and backward)."""
    return MaskEncoder(actor.features, actor.moments).apply({"params": params["params"]["encoder"]}, mask)
