import gc
import os
import resource
import subprocess
import sys

# Offscreen rendering backend, chosen before anything imports mujoco (tests only; CLIs pick it themselves).
os.environ.setdefault("MUJOCO_GL", "egl")

# Test-only: the suite's programs are tiny, so on CPU its time is mostly XLA compilation; the backend's optimisation
# level 0 without LLVM's expensive passes compiles about a third faster. Training and benchmarks keep XLA's defaults.
# An explicit level in XLA_FLAGS wins.
# XLA aborts on a flag it does not know, so a jaxlib without these flags is probed for once (the pytest-xdist workers
# inherit the result through XLA_FLAGS) and then runs with its defaults.
_FAST_COMPILE = "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"


def _with_fast_compile(flags: str) -> str:
    if "xla_backend_optimization_level" in flags:
        return flags
    fast = f"{flags} {_FAST_COMPILE}".strip()
    try:
        probe = subprocess.run(
            [sys.executable, "-c", "import jax.numpy as jnp; jnp.zeros(1).block_until_ready()"],
            env=dict(os.environ, XLA_FLAGS=fast, JAX_PLATFORMS="cpu"),
            capture_output=True,
            timeout=300,
        )
    except subprocess.TimeoutExpired:  # a probe that hangs is treated as a refusal: XLA's defaults
        return flags
    return fast if probe.returncode == 0 else flags


os.environ["XLA_FLAGS"] = _with_fast_compile(os.environ.get("XLA_FLAGS", ""))

import jax  # noqa: E402
import pytest  # noqa: E402

# Test-only: a persistent compilation cache in .jax_cache (MJX_GAP_TEST_CACHE=0 turns it off). Even in a clean
# checkout the suite reuses it, since several tests compile the same programs (a clean-clone run takes about a third
# less time with it). The pytest-xdist workers share it. Without
# a size limit JAX's file cache takes no lock and writes an entry in place, so one worker could read an entry that
# another was still writing and crash deserialising it (a segmentation fault in get_executable_and_time); with a
# limit, reads and writes hold a file lock (the filelock package).
if os.environ.get("MJX_GAP_TEST_CACHE", "1") != "0":
    jax.config.update("jax_compilation_cache_dir", os.path.join(os.path.dirname(__file__), "..", ".jax_cache"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    jax.config.update("jax_compilation_cache_max_size", 4 << 30)  # bytes; any limit turns the lock on


# Memory: a pytest-xdist worker runs many test files in one process, and every program it compiles stays in JAX's
# in-memory caches; one worker was seen at 6.3 GB resident when the kernel's OOM killer ended it ("node down: Not
# properly terminated"), with other JAX processes running beside the suite. Each module's compiled programs are
# dropped when the module is done (later modules that need them read the persistent cache), and every worker
# reports its peak resident memory at the end of the run.
@pytest.fixture(autouse=True, scope="module")
def _drop_compiled_programs():
    yield
    jax.clear_caches()
    gc.collect()


def _peak_rss_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # kB on Linux


def pytest_sessionfinish(session):
    if hasattr(session.config, "workeroutput"):  # a pytest-xdist worker: its controller prints it
        session.config.workeroutput["peak_rss_gib"] = _peak_rss_gib()


_WORKER_RSS = {}


def pytest_testnodedown(node, error):
    _WORKER_RSS[node.gateway.id] = getattr(node, "workeroutput", {}).get("peak_rss_gib")


def pytest_terminal_summary(terminalreporter):
    if _WORKER_RSS:
        peaks = ", ".join(f"{k} {v:.2f}" if v is not None else f"{k} ?" for k, v in sorted(_WORKER_RSS.items()))
        terminalreporter.write_line(f"peak resident memory per worker [GiB]: {peaks}")
    elif not hasattr(terminalreporter.config, "workeroutput"):
        terminalreporter.write_line(f"peak resident memory [GiB]: {_peak_rss_gib():.2f}")


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: longer tests (still run in CI)")
    config.addinivalue_line("markers", "render: needs an offscreen OpenGL context")


@pytest.fixture(scope="session")
def params():
    from mjx_gap.plant import PlantParams

    return PlantParams.nominal()
