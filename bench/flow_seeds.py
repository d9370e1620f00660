"""The flow stage over noise seeds: is a scenario's flow result a property of its seed?

Run: ``.venv/bin/python bench/flow_seeds.py [SCENARIO ...] [--seeds 0,1,...] [--set k=v ...]``
(default: pool, lake and sea; the configured seed and seeds 0-6; ``--set`` as in the CLI, e.g.
``--set flow.estimator.current_at=model`` for the other reading of eq 4). Each run is the real
stage (``estimate-flow``, figures included) with only ``--seed`` changed; the table has its
metrics: eq (7) iterations (+ the start's own), e_c mean (m/s), the constant-current baseline
over it, and the estimator's seconds, then how many seeds meet each of the scenario's ``flow.*``
thresholds.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from dtrepro import runner
from dtrepro.check import collect_metrics, evaluate
from dtrepro.config import load_scenario
from dtrepro.stages import STAGES


def run_seed(scenario: str, seed: int | None, out: Path, overrides: list[str]
             ) -> tuple[dict[str, float], object]:
    cfg = load_scenario(scenario, overrides, seed)
    runner.run_stage("flow", STAGES["flow"], cfg, out, None)
    metrics = dict(collect_metrics(out / cfg.name)["flow"])
    timing = json.loads((out / cfg.name / "flow" / "timing.json").read_text())
    metrics["flow.seconds"] = timing["estimator_s"]
    return metrics, cfg


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenarios", nargs="*", default=["pool", "lake", "sea"])
    parser.add_argument("--seeds", default="config,0,1,2,3,4,5,6")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        help="config override key.path=value (repeatable)")
    args = parser.parse_args()
    seeds = [None if s == "config" else int(s) for s in args.seeds.split(",")]
    for scenario in args.scenarios:
        extra = f" ({', '.join(args.overrides)})" if args.overrides else ""
        print(f"\n### {scenario}{extra}\n")
        print("| seed | eq-7 iterations (+ start) | e_c mean (1e-3 m/s) | baseline / e_c "
              "| flow.seconds |")
        print("|---|---|---|---|---|")
        passes: dict[str, int] = {}
        for seed in seeds:
            with tempfile.TemporaryDirectory() as tmp:
                metrics, cfg = run_seed(scenario, seed, Path(tmp), args.overrides)
                rows = evaluate([t for t in cfg.thresholds if t.metric.startswith("flow.")],
                                collect_metrics(Path(tmp) / cfg.name))
            for row in rows:
                passes[row.metric] = passes.get(row.metric, 0) + int(row.passed)
            init = metrics.get("flow.init_iterations", 0)
            print(f"| {cfg.seed}{' (config)' if seed is None else ''} "
                  f"| {metrics['flow.iterations']} (+{init}) "
                  f"| {1e3 * metrics['flow.e_c_mean_mps']:.2f} "
                  f"| {metrics['flow.baseline_over_estimate']:.0f} "
                  f"| {metrics['flow.seconds']:.2f} |", flush=True)
        print("\n" + ", ".join(f"`{k}` met on {v}/{len(seeds)}" for k, v in passes.items()))
        print(json.dumps({"scenario": scenario, "passes": passes, "seeds": len(seeds)}))


if __name__ == "__main__":
    main()
