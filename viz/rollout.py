"""`python -m viz.rollout` from a checkout: runs `mjx_gap.viz.rollout` (the package's module; see its --help)."""

import runpy

if __name__ == "__main__":
    runpy.run_module("mjx_gap.viz.rollout", run_name="__main__", alter_sys=True)
