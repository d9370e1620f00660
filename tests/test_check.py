"""Thresholds marked ``expected: fail``: judged and shown apart, never gating; the readings each
stage ran under are in its metrics.json."""

import json

import pytest
import yaml
from typer.testing import CliRunner

from dtrepro.check import evaluate, gate_passed
from dtrepro.cli import app
from dtrepro.config import ConfigError, Threshold, load_scenario, validate_scenario
from dtrepro.readings import READINGS

runner = CliRunner()

METRICS = {"flow": {"flow.e_c_mean_mps": 2e-3, "flow.iterations": 4}}


def _bar(bound, expected="pass", reason=""):
    return Threshold(metric="flow.e_c_mean_mps", op="<=", bound=bound, expected=expected,
                     reason=reason)


def test_status_of_each_kind_of_row():
    rows = evaluate(
        [_bar(1e-3), _bar(1e-2), _bar(1e-3, "fail", "r"), _bar(1e-2, "fail", "r")], METRICS
    )
    assert [r.status for r in rows] == ["FAIL", "pass", "expected fail", "unexpected pass"]
    assert [r.gates for r in rows] == [True, True, False, False]
    assert rows[2].reason == "r"


def test_only_gating_rows_decide_the_verdict():
    assert gate_passed(evaluate([_bar(1e-2), _bar(1e-3, "fail", "r")], METRICS))
    assert not gate_passed(evaluate([_bar(1e-3), _bar(1e-2, "fail", "r")], METRICS))


def test_a_marked_row_of_a_mixed_run_still_gates():
    rows = evaluate([_bar(1e-2, "fail", "r")], METRICS, provenance={"flow": "config changed"})
    assert not rows[0].passed and not gate_passed(rows)


def test_expected_fail_needs_a_reason():
    with pytest.raises(ValueError, match="reason"):
        _bar(1e-3, "fail")


def test_expected_fail_without_reason_in_a_file_is_one_line_naming_the_field(tmp_path):
    data = yaml.safe_load(open("configs/pool.yaml"))
    data["thresholds"][0]["expected"] = "fail"
    with pytest.raises(ConfigError, match=r"thresholds\.0\.reason"):
        validate_scenario(data)


def test_check_exits_0_when_only_a_marked_bar_fails(tmp_path):
    """Through the CLI on a short flow run: a bar the run misses gates (exit 1) until it is
    marked expected: fail (exit 0, shown as such); a marked bar it passes is an unexpected pass."""
    short = ["--set", "flow.survey.duration_s=20"]
    res = runner.invoke(app, ["estimate-flow", "pool", "--out", str(tmp_path), *short])
    assert res.exit_code == 0, res.output
    value = json.loads((tmp_path / "pool/flow/metrics.json").read_text())["flow.e_c_mean_mps"]
    data = yaml.safe_load(open("configs/pool.yaml"))
    impossible = {"metric": "flow.e_c_mean_mps", "op": "<=", "bound": value / 2}
    easy = {"metric": "flow.e_c_mean_mps", "op": "<=", "bound": value * 2}
    for marks, code in (({}, 1), ({"expected": "fail", "reason": "see benchmarks"}, 0)):
        data["thresholds"] = [{**impossible, **marks}, {**easy, "expected": "fail",
                                                        "reason": "x"}]
        path = tmp_path / "pool.yaml"
        path.write_text(yaml.safe_dump(data))
        res = runner.invoke(app, ["check", str(path), "--out", str(tmp_path), *short],
                            env={"COLUMNS": "250"})
        assert res.exit_code == code, res.output
        assert "1 of them passed unexpectedly" in " ".join(res.output.split())
    assert "2 threshold(s) marked expected: fail (not gating)" in " ".join(res.output.split())


def test_every_stage_records_the_readings_of_its_sections(tmp_path):
    res = runner.invoke(app, ["estimate-flow", "pool", "--out", str(tmp_path),
                              "--set", "flow.survey.duration_s=20"])
    assert res.exit_code == 0, res.output
    metrics = json.loads((tmp_path / "pool/flow/metrics.json").read_text())
    cfg = load_scenario("pool").model_dump()
    flow_switches = [r.path for r in READINGS if r.section == "flow"]
    assert flow_switches
    for path in flow_switches:
        node = cfg
        for part in path.split("."):
            node = node[part]
        assert metrics[f"reading.{path}"] == node
    assert not any(k.startswith("reading.comm.") for k in metrics)


def test_report_names_the_reading_a_claim_holds_under():
    from dtrepro import report

    cfg = load_scenario("pool", overrides=["comm.own_position.kind=measured"])
    claim = next(c for c in report.CLAIMS if c.key == "convergence")
    bar = Threshold(metric="m", op="<=", bound=1.0)
    rows = evaluate([bar], {"sim/dt": {"m": 0.5}})
    group = report.ClaimGroup(
        claim,
        [report.ClaimRow("m", "<=", 1.0, "", rows[0], None)],
        [(p, v, None) for p, v in report.claim_readings(cfg, claim)],
        [],
    )
    verdict = report.claim_verdict(group)
    assert verdict.startswith("holds only under reading")
    assert "comm.own_position.kind=measured (paper: twin)" in verdict
    paper_cfg = load_scenario("pool", overrides=[f"{r.path}={r.paper}" for r in READINGS])
    group.readings = [(p, v, None) for p, v in report.claim_readings(paper_cfg, claim)]
    assert report.claim_verdict(group) == "holds under the paper's reading"
    failing = evaluate([Threshold(metric="m", op="<=", bound=0.1)], {"sim/dt": {"m": 0.5}})
    group.rows = [report.ClaimRow("m", "<=", 0.1, "", failing[0], None)]
    assert report.claim_verdict(group) == "does not hold"


def _not_admissible():
    from dtrepro.control import PolicyNotAdmissibleError

    return PolicyNotAdmissibleError("learned thrust policy of vehicle 1 is not admissible")


def _no_fit():
    from dtrepro.estimation import EstimationError

    return EstimationError("local_currents: no segment of the log has a finite constant-current "
                           "fit")


@pytest.mark.parametrize(
    "failure,command,start,hint",
    [
        # a failed policy iteration is a result under that config
        (_not_admissible, "run", "error: learned thrust policy of vehicle 1",
         "control.policy.kind=acceleration"),
        # the estimator failing on its log (no finite segment, eq 7 not finite at any start)
        (_no_fit, "estimate-flow", "error: flow estimation failed: local_currents",
         "docs/benchmarks.md"),
    ],
    ids=["policy_not_admissible", "flow_estimate_not_fitted"],
)
def test_a_result_that_ends_a_stage_is_one_line_and_exit_1(monkeypatch, tmp_path, failure,
                                                           command, start, hint):
    """A result of the method that ends a stage is said in one line (exit 1), not a traceback."""
    from dtrepro import cli
    from dtrepro.estimation import EstimationError

    def fails(*args, **kwargs):
        raise failure()

    monkeypatch.setattr(cli, "load", fails)
    res = runner.invoke(app, [command, "pool", "--out", str(tmp_path)])
    assert res.exit_code == 1
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(start)
    assert hint in lines[0]
    assert issubclass(EstimationError, ValueError)  # callers that catch ValueError still do


def test_the_threshold_table_never_cuts_a_metric_name_off_a_terminal(tmp_path, monkeypatch):
    """Piped or logged (stdout not a terminal, 80 columns by default), every metric name of the
    table stands whole on one line, with its value and verdict beside it."""
    import dtrepro.check

    cfg = load_scenario("pool")
    metrics = {"sim/dt": {"swarm.final_error_max_m": 0.0142}}
    names = [t.metric for t in cfg.thresholds]
    assert max(len(n) for n in names) > 40  # long enough that 80 columns cut them before
    monkeypatch.setattr(dtrepro.check, "check_scenario",
                        lambda cfg, sdir: evaluate(cfg.thresholds, metrics))
    (tmp_path / "pool").mkdir()
    res = runner.invoke(app, ["check", "pool", "--out", str(tmp_path)], env={"COLUMNS": "80"})
    assert res.exit_code == 1  # the other metrics are missing
    lines = res.stdout.splitlines()
    assert "…" not in res.stdout
    for name in names:
        assert any(f" {name} " in line for line in lines), name
    row = next(line for line in lines if " sim/dt:swarm.final_error_max_m " in line)
    assert "0.0142" in row and "pass" in row
