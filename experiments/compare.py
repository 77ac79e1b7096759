"""Standalone script: decoupled four-state MPC vs coupled NMPC (what make demo runs).

Same as `nmpc-arm compare [options]`;
e.g. `python experiments/compare.py --json r.json --out figs`.
"""

import sys

from nmpc_arm.cli import main

if __name__ == "__main__":
    sys.exit(main(["compare", *sys.argv[1:]]))
