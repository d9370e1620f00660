"""Wall time of the issue-level CLI goals, repeated (this 2-core machine's timings vary ~±40 %).

Run: ``.venv/bin/python bench/cli_wall.py [N]`` (default N = 7; prints a markdown table).

* ``dtrepro run pool`` (every stage, the figures scheduled by the runner, then the check; goal:
  no worse than the 8.7 s warm median of issue 11), ``dtrepro estimate-flow pool`` (goal ≤ 2 s)
  and ``dtrepro simulate pool --variant all`` (goal ≤ 5 s, with the default figures; also
  ``--no-figures`` and ``--all-figures``), each a fresh process into one scratch output directory
  prepared by a first untimed run (which also fills the compiled-function cache).
* A pure-Python CPU loop timed between the runs shows how much the machine itself varied.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

BIN = Path(sys.executable).parent / "dtrepro"


def wall(args: list[str]) -> float:
    """Seconds of one CLI call (exit 1 allowed: ``run`` exits 1 when a threshold fails)."""
    t0 = time.perf_counter()
    done = subprocess.run([str(BIN), *args], capture_output=True)
    if done.returncode not in (0, 1):
        raise RuntimeError(f"dtrepro {' '.join(args)}: {done.stderr.decode()[-500:]}")
    return time.perf_counter() - t0


def cpu_probe() -> float:
    t0 = time.perf_counter()
    s = 0
    for i in range(1_000_000):
        s += i * i
    return time.perf_counter() - t0


def main(n: int) -> None:
    with tempfile.TemporaryDirectory() as out:
        wall(["run", "pool", "--out", out])  # artifacts of every stage, warm cache
        cases = {
            "run pool (goal ≤ 8.7 s)": ["run", "pool", "--out", out],
            "estimate-flow pool (goal ≤ 2 s)": ["estimate-flow", "pool", "--out", out],
            "simulate pool --variant all (goal ≤ 5 s)": ["simulate", "pool", "--out", out],
            "simulate pool --no-figures": ["simulate", "pool", "--no-figures", "--out", out],
            "simulate pool --all-figures": ["simulate", "pool", "--all-figures", "--out", out],
        }
        times: dict[str, list[float]] = {k: [] for k in cases}
        probes = []
        for _ in range(n):
            for name, args in cases.items():
                times[name].append(wall(args))
            probes.append(cpu_probe())
    print(f"| command ({n} runs) | min s | median s | max s |\n|---|---|---|---|")
    for name, ts in times.items():
        print(f"| `dtrepro {name}` | {min(ts):.2f} | {statistics.median(ts):.2f} | {max(ts):.2f} |")
    print(
        f"\nCPU probe (1e6-iteration Python loop): {min(probes):.3f}-{max(probes):.3f} s "
        f"(max/min {max(probes) / min(probes):.2f})"
    )


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 7)
