"""`dtrepro sweep`: expansion, validation, the point runner, reuse, executors, a killed point.

The CI profile runs one real 3-point sweep (short pool points, 2 workers; one point is SIGKILLed
mid-run) and tests tables and reuse on it; resuming it, ``--force`` and the Dask LocalCluster
comparison rerun points and are marked slow.
"""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import textwrap
import threading
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from dtrepro.check import collect_metrics, evaluate
from dtrepro.cli import app
from dtrepro.sweep import (
    Executor,
    _phases,
    _task,
    code_version,
    expand,
    load_sweep,
    point_row,
    reusable_result,
    run_sweep,
)

SHORT = ["sim.horizon_s=10", "change.time_s=5", "flow.survey.duration_s=10"]


def write_sweep(directory: Path, text: str, name: str = "sweep.yaml") -> Path:
    path = directory / name
    path.write_text(textwrap.dedent(text))
    return path


def short_sweep(directory: Path, name: str, seeds: list[int], extra: str = "") -> Path:
    sets = ", ".join(SHORT)
    return write_sweep(
        directory,
        f"name: {name}\nscenarios: [pool]\nseeds: {seeds}\nset: [{sets}]\n{extra}",
        f"{name}.yaml",
    )


def read_rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


# --------------------------------------------------------------------------- expansion
RANDOM_SWEEP = """\
    name: expand
    scenarios: [pool, lake]
    seeds: {first: 3, count: 2}
    set: [sim.horizon_s=20, change.time_s=10]
    grid:
      comm.sync_s: [0.5, 1.0]
    random:
      count: 3
      seed: 7
      sensors.position_sigma_m: {uniform: [0.01, 0.03]}
      energy.bit_rate_bps: {loguniform: [1.0e-3, 1.0e3]}
      comm.own_position.kind: {choice: [measured, twin]}
"""


def test_expansion_of_seeds_grid_and_random_draws(tmp_path):
    path = write_sweep(tmp_path, RANDOM_SWEEP)
    points = expand(load_sweep(path), path)
    assert len(points) == 2 * 2 * 3 * 2  # scenarios x grid x draws x seeds
    assert {p.seed for p in points} == {3, 4}
    assert len({p.id for p in points}) == len(points)
    for p in points:
        values = p.assignments()
        assert values["sim.horizon_s"] == "20"
        assert values["comm.sync_s"] in ("0.5", "1.0")
        assert 0.01 <= float(values["sensors.position_sigma_m"]) <= 0.03
        assert 1e-3 <= float(values["energy.bit_rate_bps"]) <= 1e3
        assert values["comm.own_position.kind"] in ("measured", "twin")
        assert p.cfg.seed == p.seed and p.cfg.comm.sync_s == float(values["comm.sync_s"])
    # the two seeds of one assignment share their group; groups name only swept keys
    groups = {p.group for p in points}
    assert len(groups) == 2 * 3 and all("sim.horizon_s" not in g for g in groups)
    again = expand(load_sweep(path), path)
    assert [(p.id, p.overrides) for p in again] == [(p.id, p.overrides) for p in points]
    other = write_sweep(tmp_path, RANDOM_SWEEP.replace("seed: 7", "seed: 8"), "other.yaml")
    moved = expand(load_sweep(other), other)
    assert {p.group for p in moved}.isdisjoint(groups)


def test_cases_and_config_seed(tmp_path):
    path = write_sweep(
        tmp_path,
        """\
        name: cases
        scenarios: [pool]
        cases: [[], [energy.T_b_reading=factor], [comm.sync_s=2, comm.own_position.kind=twin]]
        """,
    )
    points = expand(load_sweep(path), path)
    assert [p.group for p in points] == [
        "",
        "energy.T_b_reading=factor",
        "comm.sync_s=2;comm.own_position.kind=twin",
    ]
    assert {p.seed for p in points} == {20251}  # the config seed
    assert points[1].cfg.energy.T_b_reading == "factor"


@pytest.mark.parametrize(
    ("body", "named"),
    [
        ("grid: {sensors.bogus_sigma_m: [1.0]}", "grid.sensors.bogus_sigma_m"),
        ("grid: {comm.sync_s: []}", "grid"),
        ("grid: {}", "grid"),
        ("random: {count: 2, seed: 1, sensors.position_sigma_m: {uniform: [a, 1]}}", "uniform"),
        ("random: {count: 2, seed: 1, energy.bit_rate_bps: {loguniform: [0, 1]}}", "loguniform"),
        ("set: [comm.sync_s=-1]", "comm.sync_s"),
        ("seeds: []", "seeds"),
        ("colour: blue", "colour"),
    ],
)
def test_bad_sweep_files_exit_2_with_one_line(tmp_path, body, named):
    path = write_sweep(tmp_path, f"name: bad\nscenarios: [pool]\n{body}\n")
    result = CliRunner().invoke(app, ["sweep", str(path), "--out", str(tmp_path / "out")])
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and named in lines[0], lines
    assert "Traceback" not in result.output
    assert not (tmp_path / "out" / "sweeps").exists()  # refused before any point ran


def test_unreachable_scheduler_exits_2(tmp_path):
    path = write_sweep(tmp_path, "name: sched\nscenarios: [pool]\n")
    result = CliRunner().invoke(
        app, ["sweep", str(path), "--out", str(tmp_path), "--scheduler", "tcp://127.0.0.1:9"]
    )
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "--scheduler tcp://127.0.0.1:9: cannot connect" in lines[0]


def test_timeout_is_recorded_and_the_sweep_goes_on(tmp_path):
    path = short_sweep(tmp_path, "slowpoints", [1, 2], "timeout_s: 0.5\n")
    result = run_sweep(path, tmp_path, Executor(workers=2))
    assert result.counts == {"ok": 0, "failed": 0, "timeout": 2}
    rows = read_rows(result.directory / "points.csv")
    assert [r["status"] for r in rows] == ["timeout", "timeout"]
    assert all("0.5 s" in r["reason"] for r in rows)
    assert (result.directory / "summary.csv").is_file()
    again = run_sweep(path, tmp_path, Executor(workers=2))
    assert again.reused == 0  # timed-out points are retried


# --------------------------------------------------------------------------- a real sweep
def kill_when_started(point_dir: Path, deadline_s: float = 240.0) -> threading.Thread:
    """SIGKILL the point's process once its run has started writing (mid-point)."""

    def watch() -> None:
        end = time.monotonic() + deadline_s
        while time.monotonic() < end:
            pid_file = point_dir / "pid"
            if pid_file.is_file() and (point_dir / "pool").is_dir():
                try:
                    os.kill(int(pid_file.read_text()), signal.SIGKILL)
                except (ValueError, ProcessLookupError):
                    pass
                return
            time.sleep(0.05)

    thread = threading.Thread(target=watch, daemon=True)
    thread.start()
    return thread


@pytest.fixture(scope="module")
def killed_sweep(tmp_path_factory):
    """Seeds 1-3 of short pool points on 2 workers; seed 2's process is SIGKILLed mid-run."""
    tmp = tmp_path_factory.mktemp("sweep")
    path = short_sweep(tmp, "ci", [1, 2, 3])
    points = expand(load_sweep(path), path)
    sweep_dir = tmp / "out" / "sweeps" / "ci"
    victim = points[1]
    watcher = kill_when_started(sweep_dir / "points" / victim.id)
    result = run_sweep(path, tmp / "out", Executor(workers=2))
    watcher.join(timeout=1)
    return path, points, result


@pytest.mark.xdist_group("killed_sweep")  # one worker computes killed_sweep once
def test_killed_point_loses_only_itself(killed_sweep):
    _, points, result = killed_sweep
    rows = read_rows(result.directory / "points.csv")
    assert [r["point"] for r in rows] == [p.id for p in points]
    assert [r["status"] for r in rows] == ["ok", "failed", "ok"]
    assert rows[1]["reason"].startswith("killed by SIGKILL")
    assert not any(k.startswith("m:") and v for k, v in rows[1].items())


@pytest.mark.xdist_group("killed_sweep")  # one worker computes killed_sweep once
def test_points_csv_holds_every_metric_and_verdict(killed_sweep):
    _, points, result = killed_sweep
    rows = read_rows(result.directory / "points.csv")
    columns = list(rows[0])
    assert columns[:7] == ["point", "scenario", "seed", "status", "reason", "wall_s", "dir"]
    kinds = [c.split(":", 1)[0] for c in columns[7:]]
    assert kinds == sorted(kinds, key=["set", "m", "pass"].index)  # set:, then m:, then pass:
    for point, row in zip(points, rows, strict=True):
        if row["status"] != "ok":
            continue
        assert row["set:sim.horizon_s"] == "10" and row["seed"] == str(point.seed)
        metrics = collect_metrics(result.directory / row["dir"] / "pool")
        for stage, values in metrics.items():
            for key, value in values.items():
                cell = row[f"m:{stage}:{key}"]
                if isinstance(value, int | float):  # bools too
                    assert float(cell) == float(value), (stage, key)
                else:
                    assert cell == str(value), (stage, key)
        for check in evaluate(point.cfg.thresholds, metrics):
            assert row[f"pass:{check.metric}"] == ("" if check.value is None else
                                                   str(int(check.passed)))  # fmt: skip
        assert float(row["wall_s"]) > 0


@pytest.mark.xdist_group("killed_sweep")  # one worker computes killed_sweep once
def test_summary_statistics_over_the_ok_points(killed_sweep):
    _, _, result = killed_sweep
    rows = read_rows(result.directory / "points.csv")
    summary = read_rows(result.directory / "summary.csv")
    ok = [r for r in rows if r["status"] == "ok"]
    column = "m:sim/dt:swarm.final_error_max_m"
    (stats,) = [s for s in summary if s["column"] == column]
    values = sorted(float(r[column]) for r in ok)
    assert (stats["group"], stats["n_points"], stats["n_ok"]) == ("", "3", "2")
    assert math.isclose(float(stats["mean"]), sum(values) / 2, rel_tol=1e-12)
    assert math.isclose(float(stats["p50"]), sum(values) / 2, rel_tol=1e-12)
    assert values[0] <= float(stats["p5"]) <= float(stats["p95"]) <= values[1]
    passes = [s for s in summary if s["column"].startswith("pass:")]
    assert passes and all(s["mean"] == "" and s["pass_rate"] != "" for s in passes)
    info = json.loads((result.directory / "sweep.json").read_text())
    assert info["executor"]["kind"] == "local" and info["counts"]["failed"] == 1
    assert info["sweep"]["seeds"] == [1, 2, 3]


@pytest.mark.xdist_group("killed_sweep")  # one worker computes killed_sweep once
def test_finished_points_are_reusable_the_killed_one_is_not(killed_sweep):
    _, points, result = killed_sweep
    code = code_version()
    reusable = [
        reusable_result(p, result.directory / "points" / p.id, code) is not None for p in points
    ]
    assert reusable == [True, False, True]
    # another code version or config is not reused
    assert reusable_result(points[0], result.directory / "points" / points[0].id,
                           {**code, "dtrepro": "other"}) is None  # fmt: skip


@pytest.mark.xdist_group("killed_sweep")  # one worker computes killed_sweep once
@pytest.mark.slow
def test_rerun_resumes_only_the_killed_point_then_force_reruns_all(killed_sweep):
    path, points, result = killed_sweep
    manifest = result.directory / "points" / points[0].id / "pool" / "manifest.json"
    before = manifest.read_bytes()
    resumed = run_sweep(path, result.directory.parent.parent, Executor(workers=2))
    assert resumed.reused == 2 and resumed.counts == {"ok": 3, "failed": 0, "timeout": 0}
    assert manifest.read_bytes() == before
    forced = run_sweep(path, result.directory.parent.parent, Executor(workers=2), force=True)
    assert forced.reused == 0 and forced.counts["ok"] == 3


def artifact_hashes(sweep_dir: Path, row: dict[str, str]) -> dict[str, dict[str, str]]:
    manifest = json.loads((sweep_dir / row["dir"] / row["scenario"] / "manifest.json").read_text())
    return {  # every artifact but the wall times (timing.json)
        stage: {a: h for a, h in entry["artifacts"].items() if not a.endswith("timing.json")}
        for stage, entry in manifest["stages"].items()
    }


@pytest.mark.xdist_group("killed_sweep")  # one worker computes killed_sweep once
@pytest.mark.slow
def test_dask_local_cluster_gives_the_same_points(killed_sweep, tmp_path):
    _, _, local = killed_sweep
    path = short_sweep(tmp_path, "ci", [1, 3])  # the two points the local sweep finished
    dask = run_sweep(path, tmp_path / "out", Executor("dask", workers=2))
    assert dask.counts["ok"] == 2
    info = json.loads((dask.directory / "sweep.json").read_text())
    assert info["executor"] == {"kind": "dask", "workers": 2, "scheduler": None}
    local_rows = {r["point"]: r for r in read_rows(local.directory / "points.csv")}
    for row in read_rows(dask.directory / "points.csv"):
        other = local_rows[row["point"]]
        assert {k: v for k, v in row.items() if k != "wall_s"} == {
            k: v for k, v in other.items() if k != "wall_s"
        }
        assert artifact_hashes(dask.directory, row) == artifact_hashes(local.directory, other)


# --------------------------------------------------------------------------- figures
def fake_sweep_dir(directory: Path, grid: dict[str, list[float]]) -> Path:
    """A sweep directory of 2 seeds per grid cell with made-up metrics (no runs)."""
    import itertools

    from dtrepro.sweep import SUMMARY_COLUMNS, csv_text

    keys = list(grid)
    metric = "m:sim/dt:swarm.final_error_max_m"
    verdict = "pass:sim/dt:swarm.final_error_max_m"
    rows, summary = [], []
    for combo in itertools.product(*grid.values()):
        group = ";".join(f"{k}={v}" for k, v in zip(keys, combo, strict=True))
        values = [0.02 * sum(combo) + 0.001 * seed for seed in (1, 2)]
        for seed, value in zip((1, 2), values, strict=True):
            row = {"point": f"{group}-{seed}", "scenario": "pool", "seed": str(seed)}
            row.update(status="ok", reason="", wall_s="1.0", dir=f"points/{seed}")
            row.update({f"set:{k}": str(v) for k, v in zip(keys, combo, strict=True)})
            rows.append({**row, metric: repr(value), verdict: str(int(value <= 0.05))})
        stats = {"mean": repr(sum(values) / 2), "p5": repr(values[0]), "p50": repr(sum(values) / 2)}
        summary.append({"scenario": "pool", "group": group, "column": metric, **stats,
                        "p95": repr(values[1])})  # fmt: skip
    columns = [*rows[0]]
    (directory / "points.csv").write_text(csv_text(rows, columns))
    (directory / "summary.csv").write_text(csv_text(summary, SUMMARY_COLUMNS))
    spec = {"name": "fake", "grid": grid, "random": None, "cases": [[]]}
    (directory / "sweep.json").write_text(json.dumps({"sweep": spec}))
    return directory


def test_one_d_grid_figure_and_two_d_pass_rate_map(tmp_path):
    from dtrepro.figures.sweep_fig import _all_pass_rate, draw_sweep_figures

    (tmp_path / "one").mkdir()
    one = fake_sweep_dir(tmp_path / "one", {"comm.sync_s": [0.5, 1.0, 2.0]})
    written = draw_sweep_figures(one)
    assert sorted(p.name for p in written) == ["fig_sweep_pool.pdf", "fig_sweep_pool.png"]
    assert all(p.stat().st_size > 1000 for p in written)
    (tmp_path / "two").mkdir()
    two = fake_sweep_dir(
        tmp_path / "two", {"comm.sync_s": [0.5, 2.0], "energy.bit_rate_bps": [1.0, 2.0]}
    )
    written = draw_sweep_figures(two)
    assert sorted(p.name for p in written) == ["fig_pass_rate_pool.pdf", "fig_pass_rate_pool.png"]
    rows = read_rows(two / "points.csv")
    cell = [
        r for r in rows
        if r["set:comm.sync_s"] == "2.0" and r["set:energy.bit_rate_bps"] == "2.0"
    ]
    assert _all_pass_rate(cell) == 0.0  # 0.02 * 4 + 0.001 > 0.05
    assert _all_pass_rate(rows[:2]) == 1.0


@pytest.mark.xdist_group("killed_sweep")  # one worker computes killed_sweep once
@pytest.mark.slow
def test_two_points_building_one_cold_compile_cache_at_once(killed_sweep, tmp_path, monkeypatch):
    """Both points compile the CasADi functions into the same empty cache at the same time
    (atomic renames): both finish, with the numbers of the warm-cache points, no temp left."""
    _, _, warm = killed_sweep
    cache = tmp_path / "cache"
    monkeypatch.setenv("DTREPRO_CACHE_DIR", str(cache))
    path = short_sweep(tmp_path, "ci", [1, 3])
    cold = run_sweep(path, tmp_path / "out", Executor(workers=2))
    assert cold.counts["ok"] == 2
    libraries = list((cache / "casadi").rglob("*.so"))
    assert libraries and not [p for p in (cache / "casadi").rglob("*") if p.is_dir()]
    warm_rows = {r["point"]: r for r in read_rows(warm.directory / "points.csv")}
    for row in read_rows(cold.directory / "points.csv"):
        other = warm_rows[row["point"]]
        assert {k: v for k, v in row.items() if k != "wall_s"} == {
            k: v for k, v in other.items() if k != "wall_s"
        }


def test_dask_executor_without_distributed_is_one_line_exit_2(tmp_path, monkeypatch):
    """Without the ``dask`` extra, ``--executor dask`` (or ``--scheduler``) says how to install
    it in one line (exit 2) before any point runs; no traceback."""
    import sys

    from dtrepro.sweep import DASK_MISSING

    monkeypatch.setitem(sys.modules, "distributed", None)  # `import distributed` fails
    path = short_sweep(tmp_path, "nodask", [0])
    for extra in (["--executor", "dask"], ["--scheduler", "tcp://127.0.0.1:8786"]):
        res = CliRunner().invoke(app, ["sweep", str(path), "--out", str(tmp_path / "out"),
                                       *extra], env={"COLUMNS": "40"})
        assert res.exit_code == 2, (res.output, res.exception)
        lines = res.stderr.splitlines()
        assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
        assert lines[0] == f"error: {DASK_MISSING}"
        assert "pip install 'dtrepro[dask]'" in lines[0]
        assert not (tmp_path / "out").exists()


def test_the_dask_extra_named_in_the_message_is_pyprojects():
    import tomllib

    from dtrepro.sweep import DASK_MISSING

    pyproject = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())
    extras = pyproject["project"]["optional-dependencies"]
    assert any(dep.startswith("dask[distributed]") for dep in extras["dask"])
    assert "dtrepro[dask]" in DASK_MISSING


# --------------------------------------------------------------------------- shared upstream, bars
def test_points_of_one_seed_run_after_the_first_and_reuse_its_upstream(tmp_path):
    path = short_sweep(tmp_path, "share", [1, 2], "cases:\n  - []\n  - [comm.sync_s=0.5]\n")
    points = expand(load_sweep(path), path)
    sweep_dir = tmp_path / "out" / "sweeps" / "share"
    first, second = _phases(points, list(range(len(points))), {}, sweep_dir, share=True)
    assert sorted(points[k].seed for k, _ in first) == [1, 2]
    assert all(source is None for _, source in first)
    leader = {points[k].seed: k for k, _ in first}
    for k, source in second:
        assert source == sweep_dir / "points" / points[leader[points[k].seed]].id
    finished = {leader[1]: {"status": "ok"}}
    pending = [k for k in range(len(points)) if k != leader[1]]
    phases = _phases(points, pending, finished, sweep_dir, share=True)
    reusing = {k for phase in phases for k, source in phase if source is not None}
    assert {k for k in pending if points[k].seed == 1} <= reusing
    (alone,) = _phases(points, pending, finished, sweep_dir, share=False)
    assert [k for k, _ in alone] == pending and all(s is None for _, s in alone)


def test_a_sweep_bar_gets_its_own_column(tmp_path):
    bar_text = "bars:\n  - {metric: 'sim/dt:swarm.final_error_max_m', op: '<=', bound: 0.1}\n"
    path = short_sweep(tmp_path, "bars", [1], bar_text)
    sweep = load_sweep(path)
    (point,) = expand(sweep, path)
    (bar,) = sweep.bars
    assert bar.column == "pass:sim/dt:swarm.final_error_max_m <= 0.1"
    metrics_dir = tmp_path / "p" / "points" / point.id / "pool" / "sim" / "dt"
    metrics_dir.mkdir(parents=True)
    (metrics_dir / "metrics.json").write_text(json.dumps({"swarm.final_error_max_m": 0.07}))
    row = point_row(point, {"status": "ok"}, tmp_path / "p", sweep.bars)
    assert row[bar.column] == "1"
    assert row["pass:sim/dt:swarm.final_error_max_m"] == "0"  # the scenario's own 0.05 bar


def test_a_sweep_without_figures_runs_its_points_with_no_figures(tmp_path):
    path = short_sweep(tmp_path, "nofig", [1], "figures: false\n")
    sweep = load_sweep(path)
    (point,) = expand(sweep, path)
    assert not sweep.figures
    assert _task(point, tmp_path, 10.0, None, figures=False)["args"][-1] == "--no-figures"
    reuse = _task(point, tmp_path, 10.0, tmp_path / "leader")["args"][-2:]
    assert reuse == ["--reuse-from", str(tmp_path / "leader")]
