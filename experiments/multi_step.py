"""Standalone script: the arm's multi-joint step (paper Fig. 9).

Same as `nmpc-arm multi-step [options]`;
e.g. `python experiments/multi_step.py --json r.json --out figs`.
"""

import sys

from nmpc_arm.cli import main

if __name__ == "__main__":
    sys.exit(main(["multi-step", *sys.argv[1:]]))
