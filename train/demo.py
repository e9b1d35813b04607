"""`python -m train.demo` from a checkout: runs `mjx_gap.train.demo` (the package's module; see its --help)."""

import runpy

if __name__ == "__main__":
    runpy.run_module("mjx_gap.train.demo", run_name="__main__", alter_sys=True)
