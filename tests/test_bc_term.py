"""The behaviour-cloning term of QPG (``QPGConfig.bc_weight``, demo-augmented policy gradient)."""

import jax.numpy as jnp
import numpy as np
import pytest

from mjx_gap.algos.qpg.train import QPGConfig, add_bc_gradient, load_bc_demos


def test_bc_gradient_is_added_to_the_clipped_qpg_gradient():
    g = {"a": jnp.array([3.0, 4.0]), "b": jnp.array([0.0])}  # norm 5, clipped to 1: (0.6, 0.8)
    b = {"a": jnp.array([1.0, -1.0]), "b": jnp.array([2.0])}
    out = add_bc_gradient(g, b, 0.5, 1.0)
    np.testing.assert_allclose(out["a"], [0.6 + 0.5, 0.8 - 0.5], rtol=1e-6)
    np.testing.assert_allclose(out["b"], [1.0], rtol=1e-6)
    small = add_bc_gradient({"a": jnp.array([0.3, 0.4])}, {"a": jnp.array([1.0, 1.0])}, 2.0, 1.0)  # under the clip
    np.testing.assert_allclose(small["a"], [2.3, 2.4], rtol=1e-6)


def test_bc_term_config_and_file_errors(tmp_path):
    with pytest.raises(ValueError, match="needs bc_demos"):
        QPGConfig(bc_weight=1.0)
    with pytest.raises(ValueError, match="bc_weight and bc_decay"):
        QPGConfig(bc_weight=-1.0, bc_demos=("x.npz",))
    with pytest.raises(FileNotFoundError, match="no file"):
        load_bc_demos([str(tmp_path / "missing.npz")])
    from train.expert import build_config, make_parser

    with pytest.raises(SystemExit, match="--bc-demos: no file"):
        build_config(make_parser().parse_args(["--bc-demos", str(tmp_path / "missing.npz")]))
    path = str(tmp_path / "d.npz")  # the parser only checks that the file exists
    np.savez(path, obs=np.zeros((1, 2, 29)))
    cfg = build_config(make_parser().parse_args(["--preset", "cpu", "--bc-demos", path, "--set", "bc_weight=0.5"]))
    assert cfg.bc_demos == (path,) and cfg.bc_weight == 0.5
    cfg = build_config(make_parser().parse_args(["--preset", "cpu", "--bc-demos", path]))
    assert cfg.bc_weight == 30.0  # the default: the weight that held a clone (docs/results/stage1)
