"""`python -m train.evaluate` from a checkout: runs `mjx_gap.train.evaluate` (the package's module; see its --help)."""

import runpy

if __name__ == "__main__":
    runpy.run_module("mjx_gap.train.evaluate", run_name="__main__", alter_sys=True)
