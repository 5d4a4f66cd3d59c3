"""Run the safety gate's property-based tests (test/test_gate_properties.py) with many examples.

    .venv/bin/python bench/gate_properties.py [--examples 100000]

Each of the four properties gets ``--examples`` generated cases (default 100,000; the default test
suite runs 300); hypothesis prints its statistics per property. Prints the wall time at the end.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--examples", type=int, default=100_000, help="examples per property (default 100000)")
    ap.add_argument("-k", dest="select", default=None, help="only the properties matching this pytest -k expression")
    args = ap.parse_args(argv)
    env = {**os.environ, "GATE_PROPERTY_EXAMPLES": str(args.examples)}
    t0 = time.monotonic()
    rc = subprocess.call([sys.executable, "-m", "pytest", str(REPO / "test" / "test_gate_properties.py"), "-q",
                          "--hypothesis-show-statistics", "-p", "no:cacheprovider",
                          *(["-k", args.select] if args.select else [])], env=env, cwd=REPO)
    print(f"gate properties: {args.examples} examples per property, exit {rc}, "
          f"{time.monotonic() - t0:.0f} s wall", flush=True)
    return rc


if __name__ == "__main__":
    raise SystemExit(main())
