"""dtrepro report: claims and readings tables read from the artifacts and the sweep tables, the
paper-mapping sections, and index.html rendered in headless Chromium.

The fixtures are small fake artifacts in the formats of ``dtrepro run`` (metrics.json per stage,
manifest.json, PNGs) and of ``dtrepro sweep`` (points.csv, summary.csv), built once per module.
"""

from __future__ import annotations

import csv
import json
import os
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from dtrepro import report
from dtrepro.check import OPS
from dtrepro.cli import app
from dtrepro.config import BUILTIN_SCENARIOS, config_hash, load_scenario

SEEDS = list(range(1, 21))
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


# --------------------------------------------------------------------------- fake artifacts
def _stage_and_key(metric: str) -> tuple[str, str]:
    """The metrics.json folder and key of a threshold metric (bare keys: the key's section)."""
    if ":" in metric:
        stage, key = metric.split(":", 1)
        return stage, key
    return metric.split(".", 1)[0], metric


def _passing_value(op: str, bound: float, rng: np.random.Generator) -> float:
    """A value on the passing side of a bar (a strict bar is never met with equality)."""
    step = float(rng.uniform(0.05, 0.5)) * max(abs(bound), 1e-3)
    return bound - step if op in ("<=", "<") else bound + step


def _write_png(path: Path, colour: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(3, 2), dpi=60)
    ax.plot([0, 1, 2], [0, 1, 0], color=colour)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def _fake_run(out: Path, name: str, rng: np.random.Generator) -> dict[str, dict[str, float]]:
    """metrics.json files, a manifest and two figures of one config-seed run."""
    cfg = load_scenario(name)
    metrics: dict[str, dict[str, float]] = {}
    for th in cfg.thresholds:
        stage, key = _stage_and_key(th.metric)
        metrics.setdefault(stage, {})[key] = _passing_value(th.op, th.bound, rng)
    sdir = out / name
    for stage, values in metrics.items():
        (sdir / stage).mkdir(parents=True, exist_ok=True)
        (sdir / stage / "metrics.json").write_text(json.dumps(values))
    manifest = {
        "scenario": name, "config_hash": config_hash(cfg), "seed": cfg.seed,
        "config": json.loads(cfg.model_dump_json()), "versions": {"numpy": np.__version__},
        "git": {"commit": "0123456789abcdef", "dirty": False},
        "stages": {s.split("/")[0]: {"seconds": 1.25, "config_hash": config_hash(cfg)}
                   for s in metrics},
    }
    (sdir / "manifest.json").write_text(json.dumps(manifest))
    _write_png(sdir / "flow" / "fig_flow.png", "tab:blue")
    _write_png(sdir / "sim" / "dt" / "fig_effectiveness.png", "tab:red")
    return metrics


def _point_row(cfg, seed: int, overrides: list[tuple[str, str]], rng, status="ok") -> dict:
    row = {"point": f"p{seed:03d}{len(overrides)}", "scenario": cfg.name, "seed": seed,
           "status": status, "reason": "" if status == "ok" else "boom", "wall_s": 1.0,
           "dir": f"points/p{seed}"}
    row.update({f"set:{k}": v for k, v in overrides})
    for th in cfg.thresholds:
        stage, key = _stage_and_key(th.metric)
        value = _passing_value(th.op, th.bound, rng)
        if rng.uniform() < 0.15:  # some seeds miss a bar
            value = 2 * th.bound - value
        ok = status == "ok"
        row[f"m:{stage}:{key}"] = repr(value) if ok else ""
        row[f"pass:{th.metric}"] = str(int(OPS[th.op](value, th.bound))) if ok else ""
    return row


def _summary(points: list[dict], groups: list[str], columns: list[str]) -> list[dict]:
    """summary.csv in the sweep's long format (``groups[k]``: point k's case as the sweep spells
    it), written independently of dtrepro.report: statistics over the ok points."""
    out = []
    keys = [(p["scenario"], g) for p, g in zip(points, groups, strict=True)]
    for scenario, group in dict.fromkeys(keys):
        rows = [p for p, key in zip(points, keys, strict=True) if key == (scenario, group)]
        ok = [r for r in rows if r["status"] == "ok"]
        for column in (c for c in columns if c.startswith(("m:", "pass:"))):
            base = {"scenario": scenario, "group": group, "n_points": len(rows), "n_ok": len(ok),
                    "column": column, "mean": "", "std": "", "p5": "", "p50": "", "p95": "",
                    "pass_rate": ""}
            values = np.array([float(r[column]) for r in ok])
            if column.startswith("m:"):
                p5, p50, p95 = np.percentile(values, [5, 50, 95])
                base.update(mean=repr(float(values.mean())), std=repr(float(values.std(ddof=1))),
                            p5=repr(float(p5)), p50=repr(float(p50)), p95=repr(float(p95)))
            else:
                base["pass_rate"] = repr(float(values.mean()))
            out.append(base)
    return out


def _write_csv(path: Path, rows: list[dict], columns: list[str]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)


def _fake_sweep(directory: Path, name: str, cases: list[list[tuple[str, str]]], seeds, rng,
                fixed: list[tuple[str, str]] = ()) -> None:
    """points.csv, summary.csv, sweep.json and a figure of a sweep over ``cases`` x ``seeds``,
    every point also setting ``fixed`` (the sweep file's ``set``); the last seed of the first
    case fails."""
    cfg = load_scenario(name)
    points, groups = [], []
    for c, case in enumerate(cases):
        for seed in seeds:
            status = "failed" if (seed == seeds[-1] and c == 0) else "ok"
            points.append(_point_row(cfg, seed, [*fixed, *case], rng, status))
            groups.append(";".join(f"{k}={v}" for k, v in case))
    fixed_cols = ["point", "scenario", "seed", "status", "reason", "wall_s", "dir"]
    sets = list(dict.fromkeys(c for p in points for c in p if c.startswith("set:")))
    metric_cols = sorted(c for c in points[0] if c.startswith("m:"))
    pass_cols = [c for c in points[0] if c.startswith("pass:")]
    columns = fixed_cols + sets + metric_cols + pass_cols
    _write_csv(directory / "points.csv", points, columns)
    summary_cols = ["scenario", "group", "n_points", "n_ok", "column", "mean", "std", "p5", "p50",
                    "p95", "pass_rate"]
    _write_csv(directory / "summary.csv", _summary(points, groups, columns), summary_cols)
    sweep_file = {"name": directory.name, "set": [f"{k}={v}" for k, v in fixed]}
    (directory / "sweep.json").write_text(json.dumps({"sweep": sweep_file}))
    _write_png(directory / "metric_vs_seed.png", "tab:green")


READING_CASES = [
    [],
    [("comm.sync_s", "2.0")],
    [("comm.own_position.kind", "measured")],
    [("comm.own_position.kind", "measured"), ("comm.sync_s", "0.5")],
]


@pytest.fixture(scope="module")
def fake(tmp_path_factory):
    """A results directory with a pool run, a 20-seed sweep and a readings sweep (4 cases x 3
    seeds, every point also setting sim.dt_s)."""
    rng = np.random.default_rng(18)  # a draw where some bars, not all, miss over the seeds
    out = tmp_path_factory.mktemp("report")
    metrics = _fake_run(out, "pool", rng)
    sweep = out / "sweeps" / "seeds"
    _fake_sweep(sweep, "pool", [[]], SEEDS, rng)
    readings = out / "sweeps" / "readings"
    _fake_sweep(readings, "pool", READING_CASES, [1, 2, 3], rng, fixed=[("sim.dt_s", "0.05")])
    html_path, md_path = report.write_report(["pool"], out, sweep, readings)
    return {"out": out, "metrics": metrics, "sweep": sweep, "readings": readings,
            "html": html_path, "md": md_path.read_text()}


# --------------------------------------------------------------------------- parsing report.md
def md_table(md: str, scenario: str, heading: str) -> list[dict[str, str]]:
    """The table under ``### heading`` of ``## scenario`` in report.md, as dict rows."""
    section = md.split(f"\n## {scenario}\n", 1)[1].split("\n## ", 1)[0]
    block = section.split(f"### {heading}\n", 1)[1]
    lines: list[str] = []
    for line in block.splitlines():
        if line.startswith("|"):
            lines.append(line)
        elif lines:
            break
    cells = [re.split(r"(?<!\\)\|", ln.strip())[1:-1] for ln in lines]
    header = [c.strip() for c in cells[0]]
    return [dict(zip(header, (c.strip() for c in row), strict=True)) for row in cells[2:]]


def _read_points(directory: Path) -> list[dict[str, str]]:
    with (directory / "points.csv").open(newline="") as handle:
        return list(csv.DictReader(handle))


# --------------------------------------------------------------------------- unit tests
def test_every_threshold_of_the_shipped_configs_belongs_to_a_named_claim():
    for name in BUILTIN_SCENARIOS:
        claims = {th.metric: report.claim_of(th.metric) for th in load_scenario(name).thresholds}
        assert "other" not in claims.values(), name
        assert claims["flow.e_c_mean_mps"] == "flow"
        assert claims["sim/dt:swarm.final_error_max_m"] == "convergence"
        assert claims["sim/no-dt:swarm.min_inter_auv_distance_m"] == "safety"
        assert claims["sim/dt:twin.final_matching_error_max_m"] == "twin"
        assert claims["energy.ratio_nodt_over_dt"] == "energy"
        assert claims["sim:matching.error_ratio_nomatch_over_match"] == "matching"


def test_reading_switches_come_from_the_schema():
    paths = report.switch_paths(load_scenario("pool").__class__)
    for path in ("comm.own_position.kind", "flow.estimator.current_at", "flow.survey.source",
                 "energy.model", "topology.maximal"):
        assert path in paths
    assert "flow.estimator.backend" not in paths  # an implementation switch
    readings = dict(report.claim_readings(load_scenario("pool"), report.CLAIM_BY_KEY["energy"]))
    assert readings["energy.bit_rate_bps"] == 1000.0 and readings["energy.model"] == "paper"


def test_paper_mapping_sections_by_equation(tmp_path):
    sections = report.parse_paper_mapping()
    assert sections is not None
    eq5 = report.sections_for(sections, ["eq 5"])
    assert [report.heading_title(s.heading) for s in eq5] == ["Eq (4)–(7)"]
    assert "current_at" in eq5[0].body
    assert report.sections_for(sections, ["energy"])[0].anchor == "map-energy"
    assert report.parse_paper_mapping(tmp_path / "absent.md") is None


# --------------------------------------------------------------------------- numbers
def assert_claims_equal_points(md: str, scenario: str, points: list[dict[str, str]]) -> None:
    """Every claims-table row of report.md against its own computation from points.csv: the
    5/50/95 % percentiles over the ok points and the count of passes over the flagged points."""
    rows = md_table(md, scenario, "Claims")
    assert {r["metric"] for r in rows} == {th.metric for th in load_scenario(scenario).thresholds}
    ok = [p for p in points if p["scenario"] == scenario and p["status"] == "ok"]
    for row in rows:
        stage, key = _stage_and_key(row["metric"])
        values = np.array([float(p[f"m:{stage}:{key}"]) for p in ok if p[f"m:{stage}:{key}"]])
        p5, p50, p95 = np.percentile(values[np.isfinite(values)], [5, 50, 95])
        assert (row["p5"], row["p50"], row["p95"]) == (f"{p5:.4g}", f"{p50:.4g}", f"{p95:.4g}")
        flags = [p[f"pass:{row['metric']}"] for p in ok if p[f"pass:{row['metric']}"]]
        n_pass = sum(f == "1" for f in flags)
        assert row["seeds passed"] == f"{n_pass}/{len(flags)}"
        assert row["pass rate"] == f"{100 * n_pass / len(flags):.0f} %"


def test_claims_table_numbers_equal_points_csv_and_metrics(fake):
    rows = md_table(fake["md"], "pool", "Claims")
    assert len(rows) == len(load_scenario("pool").thresholds)
    points = _read_points(fake["sweep"])
    assert sum(p["status"] == "ok" for p in points) == len(SEEDS) - 1  # one failed point
    assert_claims_equal_points(fake["md"], "pool", points)
    for row in rows:
        stage, key = _stage_and_key(row["metric"])
        assert row["ours (config seed)"] == f"{fake['metrics'][stage][key]:.4g}"


@pytest.mark.slow
def test_report_of_a_real_sweep_equals_its_points_csv(tmp_path):
    """`dtrepro sweep` (2 short pool points) then `dtrepro report`: the numbers agree."""
    pytest.importorskip("dtrepro.sweep")
    sweep_file = tmp_path / "tiny.yaml"
    sweep_file.write_text(
        "name: tiny\nscenarios: [pool]\nseeds: [1, 2]\n"
        "set: [sim.horizon_s=10, change.time_s=5, flow.survey.duration_s=10]\n"
    )
    out = tmp_path / "out"
    runner = CliRunner()
    swept = runner.invoke(app, ["sweep", str(sweep_file), "--out", str(out), "--workers", "2"])
    assert swept.exit_code == 0, swept.output
    sweep_dir = out / "sweeps" / "tiny"
    made = runner.invoke(app, ["report", "pool", "--sweep", str(sweep_dir), "--out", str(out)])
    assert made.exit_code == 0, made.output
    points = _read_points(sweep_dir)
    assert [p["status"] for p in points] == ["ok", "ok"]
    assert_claims_equal_points((out / "report" / "report.md").read_text(), "pool", points)


def test_without_summary_csv_the_same_numbers_come_from_points_csv(fake, tmp_path):
    sweep = tmp_path / "seeds"
    sweep.mkdir()
    shutil.copy(fake["sweep"] / "points.csv", sweep / "points.csv")
    _, md_path = report.write_report(["pool"], tmp_path, sweep)
    assert md_table(md_path.read_text(), "pool", "Claims") == [
        {**row, "ours (config seed)": "—", "config seed": "—"}
        for row in md_table(fake["md"], "pool", "Claims")
    ]


def test_readings_table_numbers_equal_points_csv(fake):
    rows = md_table(fake["md"], "pool", "Readings")
    points = _read_points(fake["readings"])
    cfg = load_scenario("pool")
    claims = [c for c in report.CLAIMS if any(report.claim_of(t.metric) == c.key
                                              for t in cfg.thresholds)]
    assert [r["reading"] for r in rows] == [
        "nothing switched (config)", "comm.sync_s=2.0", "comm.own_position.kind=measured",
        "comm.own_position.kind=measured;comm.sync_s=0.5"]
    for row, case in zip(rows, READING_CASES, strict=True):
        members = [p for p in points
                   if {k: p[f"set:{k}"] for k in ("comm.sync_s", "comm.own_position.kind")
                       if p[f"set:{k}"]} == dict(case)]
        assert len(members) == 3 and all(p["set:sim.dt_s"] == "0.05" for p in members)
        for claim in claims:
            metrics = [t.metric for t in cfg.thresholds if report.claim_of(t.metric) == claim.key]
            passed = sum(all(p[f"pass:{m}"] == "1" for m in metrics) for p in members)
            stage, key = _stage_and_key(metrics[0])
            ok = [float(p[f"m:{stage}:{key}"]) for p in members if p["status"] == "ok"]
            assert row[claim.key] == f"{passed}/3 · {np.percentile(ok, 50):.4g}"


def test_report_shows_manifest_figures_and_mapping(fake):
    md = fake["md"]
    cfg = load_scenario("pool")
    assert f"config hash: {config_hash(cfg)}" in md and f"seed: {cfg.seed}" in md
    assert md_table(md, "pool", "Run")[0]["seconds"] == "1.25"
    assert "](../pool/flow/fig_flow.png)" in md and "](../pool/sim/dt/fig_effectiveness.png)" in md
    assert "](../sweeps/seeds/metric_vs_seed.png)" in md
    assert "](../sweeps/readings/metric_vs_seed.png)" in md
    assert '<a id="map-eq-4-7"></a>' in md and "(#map-eq-4-7)" in md
    assert "`comm.own_position.kind` = twin ([Eq (9)](#map-eq-9))" in md


def test_missing_mapping_and_missing_run_are_stated(tmp_path):
    _, md_path = report.write_report(["lake"], tmp_path, mapping_path=tmp_path / "none.md")
    md = md_path.read_text()
    assert "is not present (an installed package ships no docs/)" in md
    assert "no run of lake under" in md
    rows = md_table(md, "lake", "Claims")
    assert len(rows) == len(load_scenario("lake").thresholds)
    assert {r["ours (config seed)"] for r in rows} == {"—"}


def test_cli_report_writes_both_files_and_bad_sweep_exits_2(fake, tmp_path):
    runner = CliRunner()
    out = tmp_path / "cli"
    shutil.copytree(fake["out"] / "pool", out / "pool")
    ok = runner.invoke(app, ["report", "pool", "--sweep", str(fake["sweep"]), "--out", str(out)])
    assert ok.exit_code == 0, ok.output
    assert (out / "report" / "index.html").is_file() and (out / "report" / "report.md").is_file()
    bad = runner.invoke(app, ["report", "pool", "--sweep", str(tmp_path), "--out", str(out)])
    assert bad.exit_code == 2
    assert "no points.csv (run `dtrepro sweep` first)" in " ".join(bad.output.split())
    unknown = runner.invoke(app, ["report", "atlantis", "--out", str(out)])
    assert unknown.exit_code == 2 and "unknown scenario" in unknown.output


# --------------------------------------------------------------------------- Chromium
class _DomCheck(HTMLParser):
    """Counts tables and their body rows, images and their sources, and the image marker."""

    def __init__(self) -> None:
        super().__init__()
        self.tables: list[int] = []
        self.in_tbody = False
        self.img_sources: list[str] = []
        self.marker: dict[str, str] | None = None

    def handle_starttag(self, tag, attrs):
        attributes = dict(attrs)
        if tag == "table":
            self.tables.append(0)
        elif tag == "tbody":
            self.in_tbody = True
        elif tag == "tr" and self.in_tbody:
            self.tables[-1] += 1
        elif tag == "img":
            self.img_sources.append(attributes.get("src") or "")
        elif attributes.get("id") == "image-check":
            self.marker = {k: v or "" for k, v in attributes.items()}

    def handle_endtag(self, tag):
        if tag == "tbody":
            self.in_tbody = False


def _chromium(*args: str, profile: Path) -> str:
    """Run headless Chromium; its stdout (the DOM with ``--dump-dom``).

    Output goes to a file, not a pipe: Chromium's helper processes keep an inherited pipe open
    long after the browser has exited.
    """
    if CHROMIUM is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is missing on CI (.ci/run installs it)")
        pytest.skip("chromium not installed (apt-get install chromium)")
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
           "--no-first-run", "--disable-background-networking", "--disable-component-update",
           "--disable-sync", f"--user-data-dir={profile}", *args]
    stdout = profile.with_suffix(".out")
    with stdout.open("w") as out:
        subprocess.run(cmd, stdout=out, stderr=subprocess.DEVNULL, timeout=120, check=True)
    return stdout.read_text()


@pytest.mark.parametrize("embed", [False, True], ids=["linked", "embedded"])
def test_index_html_renders_in_chromium(fake, tmp_path, embed):
    html_path = fake["html"]
    if embed:
        out = tmp_path / "embedded"
        shutil.copytree(fake["out"] / "pool", out / "pool")
        html_path, _ = report.write_report(["pool"], out, fake["sweep"], fake["readings"], True)
        assert "../pool/" not in html_path.read_text()
    url = html_path.resolve().as_uri()
    shot = tmp_path / "shot.png"
    dom = _chromium(f"--screenshot={shot}", "--window-size=1400,3000", "--dump-dom", url,
                    profile=tmp_path / "profile")
    from matplotlib.image import imread

    rgb = np.round(imread(shot)[..., :3] * 255).astype(np.uint32)
    assert rgb.shape[:2] == (3000, 1400)
    colours = np.unique((rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2])
    assert rgb.std() > 10 and len(colours) > 50, "the screenshot is blank"
    check = _DomCheck()
    check.feed(dom)
    assert check.marker is not None, "the image check script did not run"
    n_images = len(check.img_sources)
    assert n_images == 4 and all(check.img_sources)  # 2 scenario figures, 2 sweep figures
    assert check.marker["data-images"] == check.marker["data-loaded"] == str(n_images)
    assert check.marker["data-failed"] == ""
    assert len(check.tables) >= 3 and all(n > 0 for n in check.tables), check.tables


def test_chromium_check_sees_a_missing_figure(fake, tmp_path):
    out = tmp_path / "broken"
    shutil.copytree(fake["out"] / "pool", out / "pool")
    html_path, _ = report.write_report(["pool"], out)
    (out / "pool" / "flow" / "fig_flow.png").unlink()
    dom = _chromium("--dump-dom", html_path.resolve().as_uri(), profile=tmp_path / "profile")
    check = _DomCheck()
    check.feed(dom)
    assert check.marker is not None
    assert (check.marker["data-images"], check.marker["data-loaded"]) == ("2", "1")
    assert check.marker["data-failed"] == "../pool/flow/fig_flow.png"


def test_thresholds_fragile_over_the_seeds_are_named(fake, tmp_path, monkeypatch):
    """Bars met on the config seed (here: every bar, the fake run's provenance taken as sound)
    but on < 95 % of the sweep's flagged seeds are named under the claims table."""
    from dtrepro.check import collect_metrics, evaluate

    monkeypatch.setattr(report, "check_scenario",
                        lambda cfg, sdir: evaluate(cfg.thresholds, collect_metrics(sdir)))
    shutil.copytree(fake["out"] / "pool", tmp_path / "pool")
    _, md_path = report.write_report(["pool"], tmp_path, fake["sweep"])
    md = md_path.read_text()
    points = [p for p in _read_points(fake["sweep"]) if p["status"] == "ok"]
    table_order = [row["metric"] for row in md_table(md, "pool", "Claims")]
    assert sorted(table_order) == sorted(th.metric for th in load_scenario("pool").thresholds)
    fragile = [metric for metric in table_order
               if sum(p[f"pass:{metric}"] == "1" for p in points) < 0.95 * len(points)]
    assert fragile and len(fragile) < len(table_order)  # the fake sweep misses some bars
    line = next(ln for ln in md.splitlines() if ln.startswith("Passed on the config seed"))
    assert line.split(": ", 1)[1].removesuffix(".").split(", ") == fragile


def test_ocean_benchmark_is_included_with_its_marked_bars(synthetic_ocean_rows, fake, tmp_path):
    """``--oceans DIR``: the benchmark's summary.md in report.md and index.html, a bar marked as
    not reproducing shown as such; a directory without summary.md exits 2 naming it."""
    points, rows, flow_oceans = synthetic_ocean_rows("lake", 4)
    summary = flow_oceans.summarise(points, rows)
    oceans = tmp_path / "oceans"
    oceans.mkdir()
    flow_oceans.write_outputs(oceans, points, rows, summary,
                              flow_oceans.markdown(summary, "synthetic oceans"))
    out = tmp_path / "with-oceans"
    shutil.copytree(fake["out"] / "pool", out / "pool")
    html_path, md_path = report.write_report(["pool"], out, oceans_dir=oceans)
    md = md_path.read_text()
    section = md.split(f"## {report.OCEANS_TITLE}\n", 1)[1]
    assert "40% of 10: expected fail" in section
    assert "- lake `verdict_1.5x_oracle_on_90pct`: expected fail (18 % of the 50" in section
    assert f"ocean benchmark: {oceans}" in md
    page = html_path.read_text()
    assert "Random and out-of-class oceans" in page and "40% of 10: expected fail" in page
    checker = _DomCheck()
    checker.feed(page)
    assert len(checker.tables) >= 2  # the claims table and the benchmark's
    result = CliRunner().invoke(app, ["report", "pool", "--oceans", str(tmp_path / "none"),
                                      "--out", str(out)])
    assert result.exit_code == 2 and "no summary.md" in " ".join(result.output.split())


# --------------------------------------------------------------------------- summary and width
def _group(rows: list[tuple[str, bool, str]], readings: list[tuple[str, object]]):
    """A claim group of bars ``(metric, passed, expected)`` resting on ``readings``."""
    from dtrepro.check import CheckRow

    checks = [CheckRow(metric, 1.0, "<=", 2.0, "", passed, "", metric.split(":")[0], "",
                       expected, "" if expected == "pass" else "r")
              for metric, passed, expected in rows]
    claim_rows = [report.ClaimRow(c.metric, c.op, c.bound, c.paper, c, None) for c in checks]
    return report.ClaimGroup(report.CLAIM_BY_KEY["convergence"], claim_rows,
                             [(path, value, None) for path, value in readings], [])


def test_claim_holds_under_the_shipped_and_the_paper_readings():
    """Known answers: the paper's verdict is the shipped one where every reading is the paper's,
    the sim/dt-literal bars' where only controller readings depart, unmeasured otherwise."""
    paper_reading = [("comm.own_position.twin_input", "twin_policy")]
    shipped_reading = [("comm.own_position.twin_input", "measured_velocity")]
    flow_reading = [("flow.survey.source", "guidance")]
    dt, literal = "sim/dt:swarm.x", "sim/dt-literal:swarm.x"
    assert report.claim_holds(_group([(dt, True, "pass")], paper_reading)) == (True, True)
    assert report.claim_holds(_group([(dt, False, "pass")], paper_reading)) == (False, False)
    both = [(dt, True, "pass"), (literal, False, "fail")]
    assert report.claim_holds(_group(both, shipped_reading)) == (True, False)
    both_pass = [(dt, True, "pass"), (literal, True, "pass")]
    assert report.claim_holds(_group(both_pass, shipped_reading)) == (True, True)
    assert report.claim_holds(_group([(dt, True, "pass")], shipped_reading)) == (True, None)
    assert report.claim_holds(_group(both_pass, flow_reading)) == (True, None)
    assert report.claim_holds(_group([], paper_reading)) == (None, None)


def test_summary_counts_the_claims_of_each_scenario(fake):
    groups = [
        _group([("sim/dt:a", True, "pass")], [("comm.own_position.twin_input", "twin_policy")]),
        _group([("sim/dt:a", True, "pass"), ("sim/dt-literal:a", False, "fail")],
               [("comm.own_position.twin_input", "measured_velocity")]),
        _group([("flow.a", True, "pass")], [("flow.survey.source", "guidance")]),
        _group([("sim/dt:a", False, "pass")], []),
        _group([], []),
    ]
    cfg = load_scenario("pool")
    one = report.ScenarioReport(cfg, fake["out"] / "pool", None, groups, [], None)
    summary = report.claim_summary(one)
    assert summary == report.ClaimSummary("pool", 4, 3, 1, 1)
    assert summary.sentence() == ("pool: 3 of 4 claims hold under the shipped readings, 1 under "
                                  "the paper's (1 not measured under the paper's readings)")
    lines = report.summary_lines([one, one])
    assert lines[-1].startswith("all scenarios: 6 of 8 claims hold under the shipped readings, "
                                "2 under the paper's")


def test_the_summary_stands_at_the_top_of_both_reports(fake):
    html_text = fake["html"].read_text()
    summary_at = html_text.index('<section id="summary"')
    assert summary_at < html_text.index('<section id="scenario-pool"')
    assert "claims hold under the shipped readings" in html_text[summary_at:]
    md = fake["md"]
    assert md.index("## Summary") < md.index("\n## pool\n")
    assert "- pool: " in md.split("## Summary", 1)[1].split("\n## ", 1)[0]


_WIDTH_PROBE = """<script>
window.addEventListener('load', function () {
  var table = document.querySelector('table.claims'), page = document.documentElement;
  var probe = document.createElement('p');
  probe.id = 'width-probe';
  probe.setAttribute('data-window', String(window.innerWidth));
  probe.setAttribute('data-page', String(page.scrollWidth));
  probe.setAttribute('data-table-right', String(Math.ceil(table.getBoundingClientRect().right)));
  document.body.appendChild(probe);
});
</script></body>"""


def test_the_claims_table_fits_a_1400_px_window(fake, tmp_path):
    """In headless Chromium at 1400 px the page has no horizontal overflow and the claims table
    ends inside the window (long metric names, verdicts and readings wrap)."""
    probed = fake["html"].with_name("probed.html")
    probed.write_text(fake["html"].read_text().replace("</body>", _WIDTH_PROBE, 1))
    shot = tmp_path / "fit.png"
    dom = _chromium(f"--screenshot={shot}", "--window-size=1400,1600", "--dump-dom",
                    probed.resolve().as_uri(), profile=tmp_path / "profile")
    found = re.search(r'id="width-probe"[^>]*', dom)
    assert found, "the width probe did not run"
    probe = dict(re.findall(r'data-([a-z-]+)="(\d+)"', found.group(0)))
    window = int(probe["window"])
    assert window == 1400
    assert int(probe["page"]) <= window, probe
    assert int(probe["table-right"]) <= window, probe


def _channel_sweep(directory: Path) -> Path:
    """A channel sweep's points.csv: the ideal and the acoustic case on 20 seeds each; the
    conventional baseline forms on every ideal seed, on 15 of 20 acoustic ones."""
    directory.mkdir(parents=True)
    columns = ["point", "scenario", "seed", "status", "set:comm.channel.kind",
               "m:energy:energy.ratio_nodt_over_dt",
               "m:energy/rejection:energy.ratio_nodt_rejection_over_dt",
               "m:sim/dt:swarm.final_error_max_m", "m:sim/dt:comm.transmissions",
               *[f"pass:{bar}" for bar in ("sim/dt:swarm.final_error_max_m",
                                            "sim/no-dt-rejection:swarm.final_error_max_m",
                                            "sim/no-dt-rejection:leader.final_target_error_m")]]
    rows = []
    for kind in ("", "acoustic"):
        for seed in range(1, 21):
            forms = "1" if kind == "" or seed <= 15 else "0"
            rows.append([f"p{kind}{seed}", "pool", seed, "ok", kind, "5.0",
                         "5.0" if kind == "" else "3.76", "0.02", "" if kind == "" else "120",
                         "1", forms, forms])
    with open(directory / "points.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(columns)
        writer.writerows(rows)
    return directory


def test_channel_sweep_gives_the_energy_claim_on_both_channels(fake, tmp_path):
    channel = _channel_sweep(tmp_path / "sweeps" / "channel")
    out = tmp_path / "with-channel"
    shutil.copytree(fake["out"] / "pool", out / "pool")
    html_path, md_path = report.write_report(["pool"], out, channel_dir=channel)
    md = md_path.read_text()
    assert report.CHANNEL_TITLE in md
    line = next(ln for ln in md.splitlines() if ln.startswith("- pool: ideal channel"))
    assert "ideal channel: holds (forms on 20/20; more energy on 20/20)" in line
    assert "acoustic channel: does not hold (forms on 15/20; more energy on 20/20)" in line
    assert "3.76 [3.76, 3.76]" in md
    assert report.CHANNEL_TITLE.split(" (")[0] in html_path.read_text()
    with pytest.raises(report.ReportError, match="--channel"):
        report.write_report(["pool"], out, channel_dir=tmp_path / "nothing")


def test_the_flow_estimates_uncertainty_is_shown_beside_its_e_c(tmp_path):
    """Item 5 of issue 27: e_c over the whole grid and over the identifiable region, with the
    σ̂ it rests on, from flow/metrics.json; absent (no section) for a run without σ̂."""
    out = tmp_path / "results"
    _fake_run(out, "pool", np.random.default_rng(3))
    path = out / "pool" / "flow" / "metrics.json"
    assert report.flow_uncertainty_lines(out / "pool") == []
    metrics = json.loads(path.read_text())
    metrics.update({"flow.e_c_mean_mps": 6.0e-4, "flow.e_c_identifiable_mean_mps": 4.5e-4,
                    "flow.identifiable_share": 0.35, "flow.sigma_mean_mps": 7.6e-3,
                    "flow.calibration_within_2sigma_share": 1.0, "flow.sigma_over_e_c": 12.7})
    path.write_text(json.dumps(metrics))
    html_path, md_path = report.write_report(["pool"], out, None, None)
    md = md_path.read_text()
    section = md.split("### Flow estimate: what the data determine\n", 1)[1].split("###", 1)[0]
    assert "- e_c over the whole grid (m/s, the paper's metric): 0.0006" in section
    assert "- e_c over the identifiable region (m/s): 0.00045" in section
    assert "identifiable share of the grid" in section and ": 0.35" in section
    assert "mean σ̂ / mean e_c: 12.7" in section
    assert "e_c over the identifiable region (m/s): 0.00045" in html_path.read_text()
