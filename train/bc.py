"""`python -m train.bc` from a checkout: runs `mjx_gap.train.bc` (the package's module; see its --help)."""

import runpy

if __name__ == "__main__":
    runpy.run_module("mjx_gap.train.bc", run_name="__main__", alter_sys=True)
