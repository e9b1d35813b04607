import os

# Offscreen rendering backend, chosen before anything imports mujoco (tests only; CLIs pick it themselves).
os.environ.setdefault("MUJOCO_GL", "egl")

import jax  # noqa: E402
import pytest

# Test-only settings: a persistent compilation cache speeds repeated CI runs.
jax.config.update("jax_compilation_cache_dir", os.path.join(os.path.dirname(__file__), "..", ".jax_cache"))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: longer tests (still run in CI)")
    config.addinivalue_line("markers", "render: needs an offscreen OpenGL context")


@pytest.fixture(scope="session")
def params():
    from mjx_gap.plant import PlantParams

    return PlantParams.nominal()
