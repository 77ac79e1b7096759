"""Standalone script: pick-and-place with an unknown payload.

Same as `nmpc-arm pick-place [options]`;
e.g. `python experiments/pick_place.py --json r.json --out figs`.
"""

import sys

from nmpc_arm.cli import main

if __name__ == "__main__":
    sys.exit(main(["pick-place", *sys.argv[1:]]))
