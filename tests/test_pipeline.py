"""End to end through the CLI on a short CI profile, manifest, determinism, stress start."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from dtrepro.cli import app

CI = [
    "--set",
    "flow.survey.duration_s=30",
    "--set",
    "sim.horizon_s=20",
    "--set",
    "change.time_s=12",
]

runner = CliRunner()


@pytest.fixture(scope="module")
def pool_run(pool_run_with):
    return pool_run_with(CI)


@pytest.mark.xdist_group("pool_ci_run")  # one worker runs the short pool run (pool_run_with)
def test_run_writes_every_stage(pool_run):
    out, result = pool_run
    assert result.exit_code in (0, 1), result.output
    assert "metrics vs thresholds" in result.output
    sdir = out / "pool"
    for rel in [
        "flow/alpha.json",
        "flow/field.csv",
        "flow/history.csv",
        "flow/metrics.json",
        "flow/fig_flow.png",
        "topology/edges.csv",
        "topology/summary.json",
        "topology/fig_topology.pdf",
        "sim/dt/trajectories.csv",
        "sim/dt/obstacles.csv",
        "sim/dt/ledger.csv",
        "sim/dt/weights.json",
        "sim/dt/irl_history.csv",
        "sim/dt/metrics.json",
        "sim/dt/matching_history.csv",
        "sim/no-dt/metrics.json",
        "sim/matching/metrics.json",
        "sim/no-matching/metrics.json",
        "energy/ledger_dt.csv",
        "energy/ledger_nodt.csv",
        "energy/metrics.json",
        "energy/fig_energy.png",
    ]:
        assert (sdir / rel).is_file(), rel
    manifest = json.loads((sdir / "manifest.json").read_text())
    assert set(manifest["stages"]) == {"flow", "topology", "sim", "energy"}
    assert len(manifest["config_hash"]) == 64
    assert manifest["seed"] == manifest["config"]["seed"]
    assert "numpy" in manifest["versions"] and "commit" in manifest["git"]
    for entry in manifest["stages"].values():
        assert entry["seconds"] >= 0 and entry["artifacts"]
        assert all(len(h) == 64 for h in entry["artifacts"].values())
    energy = json.loads((sdir / "energy/metrics.json").read_text())
    assert energy["energy.ratio_nodt_over_dt"] > 3.0  # simulated ledgers, eq (9) windows
    literal = json.loads((sdir / "sim/dt-literal/metrics.json").read_text())
    from dtrepro.readings import CONTROLLER_SECTIONS, READINGS

    for r in READINGS:  # dt-literal ran under the paper's controller readings, and says so
        if r.section in CONTROLLER_SECTIONS:
            assert literal[f"variant_reading.{r.path}"] == r.paper, r.path
    assert literal["irl.admissible"] in (0, 1)
    traj = (sdir / "sim/dt/trajectories.csv").read_text().splitlines()[0].split(",")
    for col in ("t", "auv", "x", "psi", "tau_r", "x_twin", "psi_twin"):
        assert col in traj


@pytest.mark.xdist_group("pool_ci_run")  # one worker runs the short pool run (pool_run_with)
def test_check_agrees_with_run(pool_run):
    out, result = pool_run
    check = runner.invoke(app, ["check", "pool", "--out", str(out), *CI])
    assert check.exit_code == result.exit_code
    assert "pass" in check.output or "FAIL" in check.output


@pytest.mark.xdist_group("pool_ci_run")  # one worker runs the short pool run (pool_run_with)
def test_same_seed_same_numbers(pool_run, tmp_path):
    out, _ = pool_run
    again = runner.invoke(app, ["estimate-flow", "pool", "--out", str(tmp_path), *CI])
    assert again.exit_code == 0, again.output
    a = json.loads((out / "pool/flow/alpha.json").read_text())
    b = json.loads((tmp_path / "pool/flow/alpha.json").read_text())
    assert a["estimated"] == b["estimated"]
    fa = (out / "pool/flow/field.csv").read_bytes()
    fb = (tmp_path / "pool/flow/field.csv").read_bytes()
    assert fa == fb


def test_bad_inputs_exit_2_with_one_line(tmp_path):
    for args, needle in [
        (["run", "ocean"], "unknown scenario"),
        (["estimate-flow", "pool", "--set", "sim.dt_s=-1"], "sim.dt_s"),
        (["estimate-flow", "pool", "--set", "nonsense.key=1"], "nonsense: unknown key"),
        (["check", "pool", "--out", str(tmp_path / "nothing")], "no results"),
        (["simulate", "pool", "--variant", "bogus"], "--variant"),
        (["plan-topology"], "either SCENARIO or --weights"),
    ]:
        res = runner.invoke(app, args)
        assert res.exit_code == 2, (args, res.output)
        assert needle in res.output
        assert "Traceback" not in res.output


def test_stage_needs_its_inputs(tmp_path):
    res = runner.invoke(app, ["simulate", "pool", "--out", str(tmp_path)])
    assert res.exit_code == 2
    assert "run the 'flow' stage first" in res.output


def test_plan_topology_from_weights(tmp_path):
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 10, (7, 2))
    w = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    np.savetxt(tmp_path / "W.csv", w, delimiter=",")
    res = runner.invoke(
        app,
        [
            "plan-topology",
            "--weights",
            str(tmp_path / "W.csv"),
            "--cap",
            "2",
            "--no-maximal",
            "--out",
            str(tmp_path),
        ],
    )
    assert res.exit_code == 0, res.output
    summary = json.loads((tmp_path / "topology/summary.json").read_text())
    assert summary["optimal"] and summary["cap"] == 2 and summary["maximal"] is False
    edges = (tmp_path / "topology/edges.csv").read_text().splitlines()
    assert edges[0] == "i,j,weight" and len(edges) == 1 + 6  # a spanning tree on 7 nodes
    np.savetxt(tmp_path / "bad.csv", w[:, :5], delimiter=",")
    bad = runner.invoke(
        app, ["plan-topology", "--weights", str(tmp_path / "bad.csv"), "--out", str(tmp_path)]
    )
    assert bad.exit_code == 2 and "square" in bad.output


def test_an_empty_weights_file_is_one_line_without_a_warning(tmp_path):
    import subprocess
    import sys

    (tmp_path / "empty.csv").write_text("")
    proc = subprocess.run(
        [sys.executable, "-m", "dtrepro.cli", "plan-topology", "--weights",
         str(tmp_path / "empty.csv"), "--out", str(tmp_path / "out")],
        capture_output=True, text=True,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [f"error: {tmp_path / 'empty.csv'}: empty file "
                                                "(expected an N×N CSV of numbers)"]


def test_help_lists_stages():
    res = runner.invoke(app, ["--help"])
    assert res.exit_code == 0
    for cmd in ("estimate-flow", "plan-topology", "simulate", "energy", "run", "check", "figures"):
        assert cmd in res.output


def test_out_of_class_truth_is_reported(tmp_path):
    res = runner.invoke(
        app,
        [
            "estimate-flow",
            "pool",
            "--out",
            str(tmp_path),
            "--set",
            "flow.truth=vortex",
            "--set",
            "flow.survey.duration_s=20",
            "--set",
            "flow.estimator.max_iterations=5",
        ],
    )
    assert res.exit_code == 0, res.output
    metrics = json.loads((tmp_path / "pool/flow/metrics.json").read_text())
    assert np.isfinite(metrics["flow.rmse_mps"]) and metrics["flow.rmse_mps"] > 0
    # the configured 100 instants per window are capped at the 400 / 6 = 66 logged steps
    assert metrics["flow.samples_per_window"] == metrics["flow.absolute_samples_per_window"] == 66
    alpha = json.loads((tmp_path / "pool/flow/alpha.json").read_text())
    assert alpha["truth_kind"] == "vortex" and alpha["true"] is None


def test_flow_from_the_swarms_own_windows(tmp_path):
    res = runner.invoke(
        app,
        [
            "estimate-flow",
            "pool",
            "--out",
            str(tmp_path),
            "--set",
            "flow.survey.source=swarm",
            "--set",
            "flow.survey.duration_s=30",
        ],
    )
    assert res.exit_code == 0, res.output
    metrics = json.loads((tmp_path / "pool/flow/metrics.json").read_text())
    assert metrics["flow.baseline_over_estimate"] > 1.0  # better than a constant current
    assert metrics["flow.n_residuals"] > 0


@pytest.mark.xdist_group("pool_ci_run")  # one worker runs the short pool run (pool_run_with)
def test_variants_in_worker_processes_give_the_same_numbers(pool_run, tmp_path):
    """`simulate` runs the last variant in a forked worker and draws figures in others; a run in
    one process (DTREPRO_FIGURE_WORKERS=1) writes byte-identical trajectories and metrics."""
    import os
    import shutil
    import subprocess
    import sys

    out, _ = pool_run
    runs = {}
    for workers in ("1", "2"):
        dest = tmp_path / f"w{workers}"
        for stage in ("flow", "topology"):
            shutil.copytree(out / "pool" / stage, dest / "pool" / stage)
        shutil.copy(out / "pool" / "manifest.json", dest / "pool" / "manifest.json")
        env = {**os.environ, "DTREPRO_FIGURE_WORKERS": workers}
        cmd = [sys.executable, "-m", "dtrepro.cli", "simulate", "pool", "--out", str(dest), *CI]
        done = subprocess.run(cmd + ["--no-figures"], env=env, capture_output=True, text=True)
        assert done.returncode == 0, done.stderr
        runs[workers] = dest / "pool" / "sim"
    for variant in ("dt", "no-dt", "no-matching", "matching"):
        for name in ("trajectories.csv", "metrics.json", "ledger.csv"):
            a = (runs["1"] / variant / name).read_bytes()
            b = (runs["2"] / variant / name).read_bytes()
            assert a == b, f"{variant}/{name}"
    manifests = [json.loads((r.parent / "manifest.json").read_text()) for r in runs.values()]
    hashes = [m["stages"]["sim"]["artifacts"] for m in manifests]
    same = {k: v for k, v in hashes[0].items() if "timing" not in k}
    assert same == {k: v for k, v in hashes[1].items() if "timing" not in k}  # every file recorded


# seed 1 (~4x seed 0's time on a fresh clone) is `slow`, run by `make test-all` and .ci/run
@pytest.mark.parametrize("seed", [0, pytest.param(1, marks=pytest.mark.slow)])
def test_sea_flow_bars_hold_on_other_noise_seeds(tmp_path, seed):
    """The sea's flow bars (e_c, baseline ratio, <= 10 eq-7 iterations) are not a property of
    the configured seed alone: seeds 0 and 1 needed 21 and 28 iterations (and seed 0 missed the
    e_c bar) before the measured-track reading of eq (4); the 8-seed table is
    ``bench/flow_seeds.py``. Since the data start (issue 14) the iterations bar is marked
    expected: fail; the gating bars (e_c, baseline ratio) must hold."""
    from dtrepro.check import collect_metrics, evaluate
    from dtrepro.config import load_scenario

    res = runner.invoke(app, ["estimate-flow", "sea", "--out", str(tmp_path), "--seed", str(seed)])
    assert res.exit_code == 0, res.output
    flow_bars = [t for t in load_scenario("sea").thresholds if t.metric.startswith("flow.")]
    assert {t.metric for t in flow_bars} >= {"flow.e_c_mean_mps", "flow.iterations"}
    rows = evaluate(flow_bars, collect_metrics(tmp_path / "sea"))
    assert all(row.passed for row in rows if row.gates), [
        (r.metric, r.value, r.bound) for r in rows
    ]


@pytest.mark.xdist_group("pool_ci_run")  # one worker runs the short pool run (pool_run_with)
@pytest.mark.slow  # a second short pool run (~15 s): make test-slow
def test_reuse_from_copies_the_upstream_stages_a_channel_change_leaves(pool_run, tmp_path):
    """``--reuse-from``: with only comm changed, flow and topology are copied (byte-equal, with
    ``reused_from`` in the manifest) and the closed loop runs; the channel's ledger columns
    appear."""
    src, result = pool_run
    assert result.exit_code in (0, 1), result.output
    out = tmp_path / "acoustic"
    args = ["run", "pool", "--out", str(out), "--reuse-from", str(src), *CI,
            "--set", "comm.channel.kind=acoustic"]
    again = runner.invoke(app, args)
    assert again.exit_code in (0, 1), again.output
    assert "reused from" in again.output
    manifest = json.loads((out / "pool" / "manifest.json").read_text())
    source = json.loads((src / "pool" / "manifest.json").read_text())
    for stage in ("flow", "topology"):
        assert manifest["stages"][stage]["reused_from"] == str(src / "pool")
        assert manifest["stages"][stage]["artifacts"] == source["stages"][stage]["artifacts"]
    assert "reused_from" not in manifest["stages"]["sim"]
    header = (out / "pool" / "sim" / "dt" / "ledger.csv").read_text().splitlines()[0]
    assert header.split(",")[-3:] == ["delivered", "delay_s", "stale"]
    metrics = json.loads((out / "pool" / "sim" / "dt" / "metrics.json").read_text())
    assert metrics["comm.channel"] == "acoustic" and metrics["comm.lost"] == 0
