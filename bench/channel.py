"""Print the markdown tables of a channel sweep (issue 25) for docs/benchmarks.md.

    python bench/channel.py results/sweeps/channel [--title "..."]

The tables are :func:`dtrepro.channel_summary.summarise` of the sweep's points.csv: per scenario
and case, the dt bars, the channel's counts and ages, the energy claim and event-triggered
against periodic sync.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from dtrepro.channel_summary import summarise


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep_dir", type=Path, help="DIR/sweeps/<name> (has points.csv)")
    parser.add_argument("--title", default="The acoustic channel")
    args = parser.parse_args()
    print(summarise(args.sweep_dir, args.title))


if __name__ == "__main__":
    main()
