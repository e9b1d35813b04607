"""`python -m viz.curves` from a checkout: runs `mjx_gap.viz.curves` (the package's module; see its --help)."""

import runpy

if __name__ == "__main__":
    runpy.run_module("mjx_gap.viz.curves", run_name="__main__", alter_sys=True)
