"""Standalone script: the grub's 30° step series (paper Table 1, Fig. 8).

Same as `nmpc-arm step-series [options]`;
e.g. `python experiments/step_series.py --json r.json --out figs`.
"""

import sys

from nmpc_arm.cli import main

if __name__ == "__main__":
    sys.exit(main(["step-series", *sys.argv[1:]]))
