"""Standalone script: per-step solve time of every controller.

Same as `nmpc-arm bench [options]`;
e.g. `python experiments/bench.py --json r.json --out figs`.
"""

import sys

from nmpc_arm.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", *sys.argv[1:]]))
