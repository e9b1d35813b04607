"""`python -m train.readout` from a checkout: runs `mjx_gap.train.readout` (the package's module; see its --help)."""

import runpy

if __name__ == "__main__":
    runpy.run_module("mjx_gap.train.readout", run_name="__main__", alter_sys=True)
