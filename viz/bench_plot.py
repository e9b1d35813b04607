"""`python -m viz.bench_plot` from a checkout: runs `mjx_gap.viz.bench_plot` (the package's module; see its --help)."""

import runpy

if __name__ == "__main__":
    runpy.run_module("mjx_gap.viz.bench_plot", run_name="__main__", alter_sys=True)
