"""Markdown table of every threshold of pool, lake and sea from ``results/`` (after ``make check``).

Run: ``.venv/bin/python bench/report.py [results]``.
"""

from __future__ import annotations

import sys
from pathlib import Path

from dtrepro.check import check_scenario
from dtrepro.config import load_scenario


def main(out: str = "results") -> None:
    for name in ("pool", "lake", "sea"):
        cfg = load_scenario(name)
        rows = check_scenario(cfg, Path(out) / name)
        print(f"\n### {name}\n")
        print("| metric | ours | bar | paper | result |")
        print("|---|---|---|---|---|")
        for r in rows:
            value = "—" if r.value is None else f"{r.value:.4g}"
            # pass, **FAIL**, expected fail or unexpected pass
            verdict = {"FAIL": "**FAIL**"}.get(r.status, r.status)
            print(f"| `{r.metric}` | {value} | {r.op} {r.bound:g} | {r.paper} | {verdict} |")


if __name__ == "__main__":
    main(*sys.argv[1:])
