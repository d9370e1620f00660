"""Fixtures shared by the test modules."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

from dtrepro.runner import stage_rng

# The calls of tests/test_topology.py's ``compiled_planner``: caps 2 and 3 on integral and
# fractional 4-node weights, for one of the two searches (argv[1]: "dcmst" or "maximal").
_PLANNER_WARM_UP = """
import sys
import numpy as np
from dtrepro.topology import plan_topology
w = np.array([[0.0, 1.0, 2.0, 3.0], [1.0, 0.0, 1.5, 2.5], [2.0, 1.5, 0.0, 1.0],
              [3.0, 2.5, 1.0, 0.0]])
for cap in (2, 3):
    for weights in (w, w + 0.25):
        plan_topology(weights, cap=cap, maximal=sys.argv[1] == "maximal", time_limit_s=600.0)
"""


def pytest_configure(config):
    """Under xdist, compile the planner's numba kernels into their on-disk cache (``cache=True``)
    once, in the controller, before the workers start: on a fresh clone each worker would
    otherwise compile them itself (~55 s each on an idle core). The two searches compile in two
    processes side by side; with a warm cache each loads in ~1 s."""
    if hasattr(config, "workerinput") or not getattr(config.option, "numprocesses", None):
        return
    jobs = [subprocess.Popen([sys.executable, "-c", _PLANNER_WARM_UP, search])
            for search in ("dcmst", "maximal")]
    for job in jobs:
        if job.wait() != 0:  # the tests themselves then compile (and report any error)
            config.issue_config_time_warning(pytest.PytestWarning(
                "compiling the planner's numba kernels before the workers failed"), stacklevel=2)


class FlowStreams:
    """The part of :class:`dtrepro.runner.StageContext` the flow estimate reads when called
    outside the runner: the scenario and the flow stage's named random streams (the same
    streams as ``dtrepro estimate-flow``)."""

    def __init__(self, cfg) -> None:
        self.cfg = cfg

    def sub_rng(self, key: str):
        return stage_rng(self.cfg.seed, f"flow/{key}")


@pytest.fixture
def flow_context():
    """``flow_context(cfg)``: a :class:`FlowStreams` for the scenario ``cfg``."""
    return FlowStreams


def load_bench(name: str):
    """The module ``bench/<name>.py`` (the benchmarks are scripts, not a package)."""
    path = Path(__file__).resolve().parent.parent / "bench" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def synthetic_ocean_rows():
    """``synthetic_ocean_rows(geometry, n_within, n=10)``: ``(points, rows, flow_oceans)``, n
    random oceans of ``geometry`` as ``bench/flow_oceans.py`` tabulates them (the first
    ``n_within`` at e_c = 1.2 x the oracle, the rest at 3 x, each e_c / max(oracle, floor) the
    same; P̂ = P* = 4) and the benchmark module that tabulates them."""
    flow_oceans = load_bench("flow_oceans")

    def rows(geometry: str, n_within: int, n: int = 10):
        points, table = [], []
        for k in range(n):
            ratio = 1.2 if k < n_within else 3.0
            metrics = {key: 1.0 for key in flow_oceans.METRICS}
            metrics.update({"flow.oracle_e_c_mean_mps": 1e-3, "flow.e_c_mean_mps": ratio * 1e-3,
                            "flow.estimate_over_data_floor": ratio,
                            "flow.estimate_over_floor": ratio, "flow.selected_n_neurons": 4.0,
                            "flow.search_loss": 0.0})
            points.append({"geometry": geometry, "ocean": f"random-{k}", "kind": "random"})
            table.append({"kind": "random", "status": "ok", "true_n_neurons": 4.0, **metrics})
        return points, table, flow_oceans

    return rows


@pytest.fixture(scope="session")
def pool_run_with(tmp_path_factory):
    """``pool_run_with(args)``: ``(out, result)`` of ``dtrepro run pool --out OUT *args`` through
    typer's ``CliRunner``, run once per worker for each ``args`` and shared by the modules that
    read it (tests/test_pipeline.py and tests/test_provenance.py, the same short horizons; their
    tests copy the directory before changing anything in it)."""
    from typer.testing import CliRunner

    from dtrepro.cli import app

    runs: dict[tuple[str, ...], tuple] = {}

    def run(args) -> tuple:
        key = tuple(args)
        if key not in runs:
            out = tmp_path_factory.mktemp("pool_run")
            runs[key] = (out, CliRunner().invoke(app, ["run", "pool", "--out", str(out), *key]))
        return runs[key]

    return run

