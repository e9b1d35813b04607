"""`python -m viz.feasibility` from a checkout: runs `mjx_gap.viz.feasibility` (the package's module; see its --help)."""

import runpy

if __name__ == "__main__":
    runpy.run_module("mjx_gap.viz.feasibility", run_name="__main__", alter_sys=True)
