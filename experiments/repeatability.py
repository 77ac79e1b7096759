"""Standalone script: ISO 9283 repeatability at poses 1-3 (paper Table 2).

Same as `nmpc-arm repeatability [options]`;
e.g. `python experiments/repeatability.py --json r.json --out figs`.
"""

import sys

from nmpc_arm.cli import main

if __name__ == "__main__":
    sys.exit(main(["repeatability", *sys.argv[1:]]))
