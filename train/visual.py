"""`python -m train.visual` from a checkout: runs `mjx_gap.train.visual` (the package's module; see its --help)."""

import runpy

if __name__ == "__main__":
    runpy.run_module("mjx_gap.train.visual", run_name="__main__", alter_sys=True)
