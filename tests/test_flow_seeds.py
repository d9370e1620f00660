"""The flow bars on noise seeds other than the config's (issue 14, CI profile).

Each case is the flow stage's own estimate (:func:`dtrepro.stages.flow.estimate_on_grid`: the
guidance survey, the data start that reads no truth with P̂ = P* — the reading "model order
known" —, eq 7, the constant-current baseline), judged against the scenario's own gating
``flow.*`` thresholds (a bar marked ``expected: fail`` does not gate, as in ``dtrepro check``).
The cases are two seeds per scenario that failed a flow bar with an earlier start: pool 3
(26 iterations) and 8 (e_c 3.1e-3 m/s) with the session-6 start; lake 1 (34 iterations) and 2
(e_c 3.4e-3) with the session-7 start (random layouts, both fixed by the session-8 incremental
start); sea 1 and 2 (250 and 44 iterations with the session-6 start; the sea's iteration bar is
marked expected: fail, so its e_c bars gate here). The oracle and the artifacts are left out
(they do not change the estimate); the seeds 1–20 table is in docs/benchmarks.md, session 8.
"""

from __future__ import annotations

import pytest

from dtrepro.check import evaluate, gate_passed
from dtrepro.config import load_scenario
from dtrepro.metrics import flow_metrics
from dtrepro.stages import flow as flow_stage


# `make test` runs one seed per scenario; the second (the longer estimate on a fresh clone, 60-90 s
# under load against 10-20 s) is `slow`, run by `make test-all` and .ci/run (issue 24)
@pytest.mark.parametrize(
    "scenario,seed",
    [pytest.param("pool", 3, marks=pytest.mark.slow), ("pool", 8),
     ("lake", 1), pytest.param("lake", 2, marks=pytest.mark.slow),
     pytest.param("sea", 1, marks=pytest.mark.slow), ("sea", 2)],
)
def test_flow_bars_hold_on_other_noise_seeds(scenario: str, seed: int, flow_context) -> None:
    cfg = load_scenario(scenario, [], seed)
    assert cfg.flow.estimator.family.start == "data"  # the default start reads no truth
    fit = flow_stage.estimate_on_grid(cfg, flow_context(cfg))
    metrics = flow_metrics(fit.v_true, fit.v_pred, fit.v_base, fit.estimate)
    bars = [t for t in cfg.thresholds if t.metric.startswith("flow.")]
    rows = evaluate(bars, {"flow": metrics})
    assert {row.metric for row in rows} >= {"flow.e_c_mean_mps", "flow.baseline_over_estimate"}
    failed = [(r.metric, r.value, r.op, r.bound) for r in rows if r.gates and not r.passed]
    assert gate_passed(rows), f"{scenario} seed {seed}: {failed}"
