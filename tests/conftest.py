import os
import subprocess
import sys

# Offscreen rendering backend, chosen before anything imports mujoco (tests only; CLIs pick it themselves).
os.environ.setdefault("MUJOCO_GL", "egl")

# Test-only: the suite's programs are tiny, so on CPU its time is mostly XLA compilation; the backend's optimisation
# level 0 without LLVM's expensive passes compiles about a third faster (tests/test_qpg.py cold: 270 s -> 189 s,
# docs/RESULTS.md "CPU test suite"). Training and benchmarks keep XLA's defaults. An explicit level in XLA_FLAGS wins.
# XLA aborts on a flag it does not know, so a jaxlib without these flags is probed for once (the pytest-xdist workers
# inherit the result through XLA_FLAGS) and then runs with its defaults.
_FAST_COMPILE = "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"


def _with_fast_compile(flags: str) -> str:
    if "xla_backend_optimization_level" in flags:
        return flags
    fast = f"{flags} {_FAST_COMPILE}".strip()
    try:
        probe = subprocess.run([sys.executable, "-c", "import jax.numpy as jnp; jnp.zeros(1).block_until_ready()"],
                               env=dict(os.environ, XLA_FLAGS=fast, JAX_PLATFORMS="cpu"), capture_output=True, timeout=300)  # fmt: skip
    except subprocess.TimeoutExpired:  # a probe that hangs is treated as a refusal: XLA's defaults
        return flags
    return fast if probe.returncode == 0 else flags


os.environ["XLA_FLAGS"] = _with_fast_compile(os.environ.get("XLA_FLAGS", ""))

import jax  # noqa: E402
import pytest  # noqa: E402

# Test-only: a persistent compilation cache in .jax_cache (MJX_GAP_TEST_CACHE=0 turns it off). Even in a clean
# checkout the suite reuses it, since several tests compile the same programs: a clean-clone run without it took
# 23 min 6 s against 15 min 12 s with it (docs/RESULTS.md "CPU test suite"). The pytest-xdist workers share it. Without
# a size limit JAX's file cache takes no lock and writes an entry in place, so one worker could read an entry that
# another was still writing and crash deserialising it (a segmentation fault in get_executable_and_time); with a
# limit, reads and writes hold a file lock (the filelock package).
if os.environ.get("MJX_GAP_TEST_CACHE", "1") != "0":
    jax.config.update("jax_compilation_cache_dir", os.path.join(os.path.dirname(__file__), "..", ".jax_cache"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    jax.config.update("jax_compilation_cache_max_size", 4 << 30)  # bytes; any limit turns the lock on


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: longer tests (still run in CI)")
    config.addinivalue_line("markers", "render: needs an offscreen OpenGL context")


@pytest.fixture(scope="session")
def params():
    from mjx_gap.plant import PlantParams

    return PlantParams.nominal()
