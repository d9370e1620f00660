"""Golden artifacts: every CSV / JSON a full run writes is byte-identical to the stored hashes.

The goldens in ``tests/goldens/<scenario>.json`` map each artifact (relative to the scenario
directory) to its SHA-256 for ``dtrepro run <scenario>`` on the config seed. Wall times live only in
``timing.json`` files and the manifest, which are not compared. A change that must move a number
regenerates the goldens in a commit of its own that says why::

    python tests/test_goldens.py --write pool lake sea

The CI profile compares the pool; ``-m slow`` adds the lake and the sea, and ``make check``
compares the results it has just written (``python tests/test_goldens.py --compare results pool
lake sea``).
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import pytest

GOLDEN_DIR = Path(__file__).resolve().parent / "goldens"
NOT_COMPARED = {"manifest.json", "timing.json"}


def artifact_hashes(scenario_dir: Path) -> dict[str, str]:
    """SHA-256 of every CSV / JSON artifact under ``scenario_dir`` (timings, manifest excluded)."""
    out = {}
    for path in sorted(scenario_dir.rglob("*")):
        if path.suffix in (".csv", ".json") and path.name not in NOT_COMPARED:
            out[path.relative_to(scenario_dir).as_posix()] = hashlib.sha256(
                path.read_bytes()
            ).hexdigest()
    return out


def run_scenario(scenario: str, out: Path) -> Path:
    """``dtrepro run SCENARIO --out OUT`` through the CLI; returns the scenario directory."""
    cmd = [sys.executable, "-m", "dtrepro.cli", "run", scenario, "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode in (0, 1), proc.stderr[-2000:]
    return out / scenario


def differences(scenario: str, scenario_dir: Path) -> list[str]:
    """Differences between the artifacts in ``scenario_dir`` and the stored goldens."""
    golden = json.loads((GOLDEN_DIR / f"{scenario}.json").read_text())
    now = artifact_hashes(scenario_dir)
    problems = [f"missing: {k}" for k in sorted(set(golden) - set(now))]
    problems += [f"new: {k}" for k in sorted(set(now) - set(golden))]
    problems += [f"changed: {k}" for k in sorted(golden) if k in now and now[k] != golden[k]]
    return problems


def compare(scenario: str, out: Path) -> list[str]:
    """Differences between a fresh run and the stored goldens (empty when identical)."""
    return differences(scenario, run_scenario(scenario, out))


def test_pool_artifacts_equal_the_goldens(tmp_path):
    assert compare("pool", tmp_path) == []


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["lake", "sea"])
def test_lake_and_sea_artifacts_equal_the_goldens(scenario, tmp_path):
    assert compare(scenario, tmp_path) == []


if __name__ == "__main__":  # pragma: no cover - regenerating the goldens is a deliberate act
    import argparse
    import tempfile

    parser = argparse.ArgumentParser(description="write or compare tests/goldens/<scenario>.json")
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--write", nargs="+", metavar="SCENARIO", help="run and store hashes")
    group.add_argument("--compare", nargs="+", metavar=("DIR", "SCENARIO"),
                       help="compare the results already in DIR/<scenario>/ with the goldens")
    args = parser.parse_args()
    if args.compare:
        out_dir, *names = args.compare
        bad = {name: differences(name, Path(out_dir) / name) for name in names}
        for name, problems in bad.items():
            print(f"{name}: " + ("artifacts equal the goldens" if not problems else
                                 f"{len(problems)} differ: " + "; ".join(problems[:8])))
        sys.exit(1 if any(bad.values()) else 0)
    GOLDEN_DIR.mkdir(exist_ok=True)
    for name in args.write:
        with tempfile.TemporaryDirectory() as tmp:
            hashes = artifact_hashes(run_scenario(name, Path(tmp)))
        text = json.dumps(hashes, indent=1, sort_keys=True) + "\n"
        (GOLDEN_DIR / f"{name}.json").write_text(text)
        print(f"{name}: {len(hashes)} artifacts")
