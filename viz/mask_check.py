"""`python -m viz.mask_check` from a checkout: runs `mjx_gap.viz.mask_check` (the package's module; see its --help)."""

import runpy

if __name__ == "__main__":
    runpy.run_module("mjx_gap.viz.mask_check", run_name="__main__", alter_sys=True)
