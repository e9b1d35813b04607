"""Export a trained policy as an ONNX model for inference outside JAX (onnxruntime, onboard computers).

    python -m mjx_gap.export --checkpoint pretrained/expert --out expert.onnx

The graph is written with ONNX's own builder (``onnx.helper``), layer by layer from the checkpoint's parameters:
the policies are a few dense, convolution and GRU layers, and the converters from JAX (jax2onnx, or tf2onnx after
jax2tf) would bring orbax, equinox, TensorFlow or a model hub into the dependencies for no gain here.

- The privileged expert: input ``obs`` (N, 29), the observation normaliser folded in; output ``action`` (N, 4),
  the deterministic action tanh(μ).
- The visual actor: inputs ``mask`` (N, 84, W) float (0 or 1), ``lowdim`` (N, 12) (already ×10, as the
  environment gives it) and ``carry`` (N, 256), the GRU state (zeros at an episode's start); outputs ``action``
  (N, 4) and ``carry_out`` (N, 256), to feed back as the next step's ``carry``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys

import numpy as np

OPSET = 17  # LayerNormalization is in the default domain from opset 17
MIN_STD, CLIP = 0.1, 5.0  # RunningStats.normalize's defaults


class _Graph:
    """Nodes and initialisers of one ONNX graph, named in order."""

    def __init__(self):
        self.nodes, self.inits, self._n = [], [], 0

    def const(self, value, name: str = "c", dtype=np.float32) -> str:
        from onnx import numpy_helper

        self._n += 1
        full = f"{name}_{self._n}"
        self.inits.append(numpy_helper.from_array(np.asarray(value, dtype), full))
        return full

    def op(self, kind: str, *inputs: str, out: str | None = None, **attrs) -> str:
        from onnx import helper

        self._n += 1
        out = out or f"{kind.lower()}_{self._n}"
        self.nodes.append(helper.make_node(kind, list(inputs), [out], **attrs))
        return out

    def dense(self, x: str, p: dict) -> str:
        y = self.op("MatMul", x, self.const(p["kernel"], "kernel"))
        return self.op("Add", y, self.const(p["bias"], "bias")) if "bias" in p else y

    def mlp(self, x: str, p: dict, elu_out: bool = False) -> str:
        """flax ``networks.MLP``: Dense (+ LayerNorm) + ELU per hidden layer, a linear output layer."""
        depth = sum(k.startswith("Dense_") for k in p)
        for i in range(depth):
            x = self.dense(x, p[f"Dense_{i}"])
            if i < depth - 1 or elu_out:
                if f"LayerNorm_{i}" in p:
                    ln = p[f"LayerNorm_{i}"]
                    x = self.op(
                        "LayerNormalization",
                        x,
                        self.const(ln["scale"], "scale"),
                        self.const(ln["bias"], "ln_bias"),
                        axis=-1,
                        epsilon=1e-6,
                    )
                x = self.op("Elu", x, alpha=1.0)
        return x

    def model(self, inputs: list, outputs: list, name: str):
        from onnx import TensorProto, checker, helper

        def info(n, shape):
            return helper.make_tensor_value_info(n, TensorProto.FLOAT, shape)

        graph = helper.make_graph(self.nodes, name, [info(*i) for i in inputs], [info(*o) for o in outputs], self.inits)
        model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="mjx_gap")
        checker.check_model(model)
        return model


def _params(tree) -> dict:
    import jax

    return jax.tree.map(np.asarray, tree)


def expert_model(actor_params, obs_stats):
    """The privileged expert (``networks.Actor``) with its normaliser: obs (N, 29) -> action (N, 4)."""
    p = _params(actor_params)["params"]["MLP_0"]
    g = _Graph()
    mean = np.asarray(obs_stats.mean, np.float32)
    std = np.maximum(np.sqrt(np.asarray(obs_stats.var, np.float32)), MIN_STD)
    x = g.op("Div", g.op("Sub", "obs", g.const(mean, "mean")), g.const(std, "std"))
    x = g.op("Clip", x, g.const(-CLIP, "lo"), g.const(CLIP, "hi"))
    g.op("Tanh", g.mlp(x, p), out="action")
    dim = mean.shape[0]
    return g.model([("obs", ["N", dim])], [("action", ["N", 4])], "mjx_gap_expert")


def visual_model(actor, actor_params, mask_shape):
    """The visual actor (``networks.VisualActor``): (mask, lowdim, carry) -> (action, carry_out)."""
    if actor.moments:
        raise ValueError("export: visual actors fed the mask's image moments are not supported")
    p = _params(actor_params)["params"]
    g = _Graph()
    x = g.op("Unsqueeze", "mask", g.const([1], "axes", np.int64))  # (N, 1, 84, W): one channel, NCHW
    enc = p["encoder"]
    for i, (k, s) in enumerate(((8, 4), (4, 2), (3, 1))):
        c = enc[f"Conv_{i}"]
        w = np.transpose(c["kernel"], (3, 2, 0, 1))  # flax HWIO -> ONNX OIHW
        x = g.op("Conv", x, g.const(w, "conv_w"), g.const(c["bias"], "conv_b"), kernel_shape=[k, k], strides=[s, s])
        x = g.op("Elu", x, alpha=1.0)
    x = g.op("Flatten", g.op("Transpose", x, perm=[0, 2, 3, 1]), axis=1)  # flax flattens (H, W, C)
    if "Dense_0" in enc:
        x = g.op("Elu", g.dense(x, enc["Dense_0"]), alpha=1.0)
    x = g.op("Concat", x, "lowdim", axis=-1)
    cell = p["GRUCell_0"]

    def gate(name_i, name_h, fn):
        return g.op(fn, g.op("Add", g.dense(x, cell[name_i]), g.dense("carry", cell[name_h])))

    r = gate("ir", "hr", "Sigmoid")
    z = gate("iz", "hz", "Sigmoid")
    n = g.op("Tanh", g.op("Add", g.dense(x, cell["in"]), g.op("Mul", r, g.dense("carry", cell["hn"]))))
    # new carry = (1 - z) n + z h = n + z (h - n)
    h = g.op("Add", n, g.op("Mul", z, g.op("Sub", "carry", n)), out="carry_out")
    g.op("Tanh", g.mlp(h, p["MLP_0"]), out="action")
    gru = actor.gru
    return g.model(
        [("mask", ["N", *mask_shape]), ("lowdim", ["N", 12]), ("carry", ["N", gru])],
        [("action", ["N", 4]), ("carry_out", ["N", gru])],
        "mjx_gap_visual",
    )


def checkpoint_model(ckpt_dir: str):
    """The ONNX model of a QPG run directory's policy (expert or visual)."""
    from mjx_gap.policy import ActorSpec, load_policy

    cfg, actor_params, stats, _, _ = load_policy(ckpt_dir)
    spec = ActorSpec(cfg)
    if spec.visual:
        return visual_model(spec.net, actor_params, tuple(spec.mask_shape))
    return expert_model(actor_params, stats)


def fly_onnx(model, env_cfg, key, episodes: int):
    """Fly ``episodes`` full episodes with ``model`` run step by step in onnxruntime (CPU), the environment stepped
    in JAX (``env_cfg.physics``: MJX by default) exactly as ``qpg.train.evaluate`` steps it, from the resets that
    ``evaluate(env_cfg, ..., key, episodes, batch=episodes)`` draws. Returns the per-episode success flags (bool)."""
    import jax
    import onnxruntime as ort

    from mjx_gap.env import GapEnv, step_frozen

    sess = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    names = [i.name for i in sess.get_inputs()]
    env = GapEnv(env_cfg)
    s = jax.vmap(env.reset)(jax.random.split(jax.random.split(key)[1], episodes))
    step = jax.jit(lambda st, a: step_frozen(env, st, a))
    carry = None
    if "carry" in names:
        carry = np.zeros((episodes, next(i for i in sess.get_inputs() if i.name == "carry").shape[1]), np.float32)
    for _ in range(env_cfg.episode_steps):
        obs = jax.device_get(s.obs)
        if carry is None:
            (action,) = sess.run(["action"], {"obs": np.asarray(obs["privileged"], np.float32)})
        else:
            action, carry = sess.run(
                ["action", "carry_out"],
                {"mask": np.asarray(obs["mask"], np.float32), "lowdim": obs["lowdim"], "carry": carry},
            )
        s = step(s, action)
    return np.asarray(s.metrics["success"])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", required=True, help="run directory with config.json and policy.msgpack")
    ap.add_argument("--out", required=True, help="the .onnx file to write")
    ap.add_argument(
        "--verify",
        type=int,
        default=0,
        metavar="EPISODES",
        help="then fly this many episodes of the train suite with the written model in onnxruntime and "
        "with the JAX policy (MJX physics, seed 0) and compare their success",
    )
    a = ap.parse_args(argv)
    if a.verify < 0:
        ap.error(f"--verify {a.verify}: a number of episodes must be >= 0")
    for name in ("config.json", "policy.msgpack"):
        if not os.path.isfile(os.path.join(a.checkpoint, name)):
            ap.error(f"--checkpoint {a.checkpoint}: no {name} there (not a run directory)")
    if os.path.isdir(a.out):
        ap.error(f"--out {a.out} is a directory; name the .onnx file to write")
    try:
        model = checkpoint_model(a.checkpoint)
    except (ValueError, KeyError) as e:
        ap.error(f"--checkpoint {a.checkpoint}: {e}")
    tmp = f"{a.out}.tmp{os.getpid()}"
    with open(tmp, "wb") as f:
        f.write(model.SerializeToString())
    os.replace(tmp, a.out)
    ins = ", ".join(i.name for i in model.graph.input)
    outs = ", ".join(o.name for o in model.graph.output)
    print(f"wrote {a.out}: inputs {ins} -> outputs {outs} (opset {OPSET})")
    if a.verify:
        import jax

        from mjx_gap.env import full_distribution
        from mjx_gap.evaluation import evaluate
        from mjx_gap.policy import load_policy, make_policy

        cfg, ap_, stats, _, _ = load_policy(a.checkpoint)
        env_cfg = dataclasses.replace(full_distribution(cfg.env), physics="mjx")  # SPEC §11's evaluation physics
        key = jax.random.PRNGKey(0)
        got = fly_onnx(model, env_cfg, key, a.verify)
        ref = evaluate(env_cfg, make_policy(cfg, ap_, stats), key, a.verify, batch=a.verify)["success"]
        print(
            f"closed loop, {a.verify} episodes ({env_cfg.physics}): success onnxruntime {got.mean():.3f}, JAX {ref:.3f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
