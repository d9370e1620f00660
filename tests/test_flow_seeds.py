"""The flow bars on noise seeds other than the config's (issue 14, CI profile).

Each case is the flow stage's own estimate (:func:`dtrepro.stages.flow.estimate_on_grid`: the
guidance survey, the data start that reads no truth with P̂ = P* — the reading "model order
known" —, eq 7, the constant-current baseline), judged against the scenario's own gating
``flow.*`` thresholds (a bar marked ``expected: fail`` does not gate, as in ``dtrepro check``).
The cases are the scenarios as configured with two seeds that failed a flow bar with the
session-6 start (3 s segments, screen by the residual reached): pool 3 (26 iterations) and 8
(e_c 3.1e-3 m/s), lake 1 (e_c 4.8e-3) and 2 (e_c 1.41e-2); the CI profile runs those four (the
two lake seeds still fail a bar with the session-7 start: marked strict xfail with the measured
values); the sea's seeds 1 and 2 are marked slow. The oracle and the artifacts are left
out (they do not change the estimate); the seeds 1–20 table is in docs/benchmarks.md, session 7.
"""

from __future__ import annotations

import pytest

from dtrepro.check import evaluate, gate_passed
from dtrepro.config import load_scenario
from dtrepro.metrics import flow_metrics
from dtrepro.runner import stage_rng
from dtrepro.stages import flow as flow_stage


class _FlowContext:
    """The part of :class:`dtrepro.runner.StageContext` the estimate reads: the scenario and the
    flow stage's named random streams (the same streams as ``dtrepro estimate-flow``)."""

    def __init__(self, cfg) -> None:
        self.cfg = cfg

    def sub_rng(self, key: str):
        return stage_rng(self.cfg.seed, f"flow/{key}")


# the sea's eq 7 may run to its 250-iteration cap (seed 1: 250 with 6 s segments alone, 21 with
# the default [3, 6]; its flow.iterations bar is marked expected: fail): outside the CI profile
_SEA = pytest.mark.slow


# measured failures of the shipped data start (strict: a fix turns them into a failure to mark)
_LAKE_1 = pytest.mark.xfail(strict=True, reason="e_c 6.5e-4 passes, but eq 7 takes 34 "
                            "iterations (bar 10) from the start the screen chooses")
_LAKE_2 = pytest.mark.xfail(strict=True, reason="the screened starts of both segment lengths "
                            "lead to a wrong basin: e_c 3.4e-3 m/s (bar 1e-3)")


@pytest.mark.parametrize(
    "scenario,seed",
    [("pool", 3), ("pool", 8),
     pytest.param("lake", 1, marks=_LAKE_1), pytest.param("lake", 2, marks=_LAKE_2),
     pytest.param("sea", 1, marks=_SEA), pytest.param("sea", 2, marks=_SEA)],
)
def test_flow_bars_hold_on_other_noise_seeds(scenario: str, seed: int) -> None:
    cfg = load_scenario(scenario, [], seed)
    assert cfg.flow.estimator.family.start == "data"  # the default start reads no truth
    fit = flow_stage.estimate_on_grid(cfg, _FlowContext(cfg))
    metrics = flow_metrics(fit.v_true, fit.v_pred, fit.v_base, fit.estimate)
    bars = [t for t in cfg.thresholds if t.metric.startswith("flow.")]
    rows = evaluate(bars, {"flow": metrics})
    assert {row.metric for row in rows} >= {"flow.e_c_mean_mps", "flow.baseline_over_estimate"}
    failed = [(r.metric, r.value, r.op, r.bound) for r in rows if r.gates and not r.passed]
    assert gate_passed(rows), f"{scenario} seed {seed}: {failed}"
