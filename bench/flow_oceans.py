"""The flow estimator on oceans nobody tuned: random in-class truths and two out-of-class fields.

Run: ``.venv/bin/python bench/flow_oceans.py [--quick] [--workers 2] [--out DIR] [--set k=v ...]``

For every scenario geometry of ``tests/data/oceans/random_oceans.yaml`` (pool, lake, sea) it runs
the real stage as a user would — ``python -m dtrepro.cli estimate-flow GEOMETRY --set
flow.truth=random --set flow.random.seed=S --out DIR`` for each of the file's 50 seeds, and
``--set flow.truth=vortex`` / ``--set flow.truth=tidal`` (the two out-of-class fields) — each as a
subprocess through :func:`dtrepro.sweep.run_point` (threads pinned as in a sweep). ``dtrepro
sweep`` itself runs the whole pipeline per point (``dtrepro run``: minutes), so this script drives
the same point runner with the ``estimate-flow`` command instead. The noise seed is each
scenario's config seed; ``--set`` overrides (e.g. an estimator reading) apply to every point.

It reads each point's ``flow/metrics.json`` — ``flow.e_c_mean_mps`` (e_c),
``flow.true_speed_mean_mps`` (the field's mean speed on the grid),
``flow.baseline_e_c_mean_mps`` (the constant-current baseline) and, when the estimator writes
it, ``flow.oracle_e_c_mean_mps`` (the same family fitted to the true current along the same
tracks; NaN when absent) and ``flow.data_floor_e_c_mean_mps`` (eq 7 on the same noisy log from
the oracle's alpha: what the data and the twin leave in the family's best noise-free basin) —
and writes ``points.csv``,
``summary.json`` and ``summary.md`` (the tables printed): per geometry the fraction of random
oceans with e_c <= 1.5 x oracle and with e_c <= 1.5 x max(oracle, data floor), the share of
search losses, the e_c / mean speed distribution (median, p90) and the
e_c / baseline median; per out-of-class field e_c, the oracle, e_c / oracle and baseline / e_c.

``--summarise-only`` runs nothing and tabulates the points already recorded in ``--out`` (a
missing point counts as failed).

``--quick`` (the CI profile): three random oceans per geometry and a 20 s survey
(``flow.survey.duration_s=20.0``) for every point. A point whose ``point.json`` records the same
config hash and code version as now is reused (``--force`` reruns).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import yaml

from dtrepro import sweep
from dtrepro.config import config_hash, load_scenario

ROOT = Path(__file__).resolve().parent.parent
SEEDS_FILE = ROOT / "tests" / "data" / "oceans" / "random_oceans.yaml"
OUT_OF_CLASS = ("vortex", "tidal")
QUICK_OCEANS = 3
QUICK_OVERRIDES = ("flow.survey.duration_s=20.0",)
ORACLE_FACTOR = 1.5  # issue 14: a random in-class ocean's e_c <= 1.5 x its oracle's ...
ORACLE_SHARE = 0.9  # ... on >= 90 % of the oceans of a geometry
OUT_OF_CLASS_FACTOR = 2.0  # issue 14: an out-of-class field's e_c <= 2 x the oracle's
METRICS = (
    "flow.e_c_mean_mps",
    "flow.true_speed_mean_mps",
    "flow.baseline_e_c_mean_mps",
    "flow.oracle_e_c_mean_mps",
    "flow.iterations",
    "flow.converged",
    "flow.estimate_standard_error_mps",
    "flow.estimate_over_floor",
    "flow.data_floor_e_c_mean_mps",
    "flow.estimate_over_data_floor",
    "flow.search_loss",
    "flow.residual_norm",
    "flow.data_floor_residual_norm",
    "flow.selected_n_neurons",
    "flow.sigma_mean_mps",
    "flow.calibration_within_2sigma_share",
    "flow.sigma_over_e_c",
    "flow.identifiable_share",
    "flow.e_c_identifiable_mean_mps",
)
CALIBRATION_SHARE = 0.85  # issue 27: median share of grid points with |v̂ - v| <= 2 σ̂ >= 85 % ...
OVERCONFIDENCE = 0.2  # ... and no ocean with mean σ̂ < 0.2 x its e_c
COVERS_E_C = 0.5  # on scenarios the tests never saw, 2 σ̂ (mean) >= e_c (mean): σ̂ / e_c >= 0.5
TWIN_ERROR_FACTOR = 1.5  # issue 27: with a twin a few per cent off, e_c within 1.5 x of the
TWIN_ERROR_SHARE = 0.8  # same ocean's with the exact twin (--against), on >= 80 % of the oceans
#: the benchmark's bars that do not reproduce after real attempts: (geometry, verdict key of
#: the geometry's summary, or "field:key" for an out-of-class field's) -> one-line reason. Each
#: is judged and shown as "expected fail" (or "unexpected pass"), as ``dtrepro check`` shows a
#: threshold marked ``expected: fail``.
_SHARE_REASON = ("{} of the 50 oceans within 1.5 x {} at session 10 (P̂ = P*): other basins of "
                 "plausible layouts and runaway neurons; docs/benchmarks.md, 'Random oceans: all "
                 "50 per geometry'")
_TWIN_REASON = ("{} of oceans 1-16 within 1.5 x the exact twin's e_c with the twin's factors "
                "estimated (prior: {}): 9 of the 16 misses over 3 geometries are search losses "
                "(another basin, > 1.4 x their own data floor), 7 sit at the data floor the "
                "estimated factors (1-2 % off) leave; docs/benchmarks.md, 'A twin a few per cent "
                "off (session 16)'")
EXPECTED_FAIL: dict[tuple[str, str], str] = {
    ("pool", "verdict_1.5x_oracle_on_90pct"): _SHARE_REASON.format("16 %", "the oracle"),
    ("lake", "verdict_1.5x_oracle_on_90pct"): _SHARE_REASON.format("18 %", "the oracle"),
    ("sea", "verdict_1.5x_oracle_on_90pct"): _SHARE_REASON.format("20 %", "the oracle"),
    ("pool", "verdict_1.5x_data_floor_on_90pct"): _SHARE_REASON.format("56 %", "the data floor"),
    ("lake", "verdict_1.5x_data_floor_on_90pct"): _SHARE_REASON.format("54 %", "the data floor"),
    ("sea", "verdict_1.5x_data_floor_on_90pct"): _SHARE_REASON.format("62 %", "the data floor"),
    ("lake", "twin_error:verdict_within_1.5x_on_80pct"): _TWIN_REASON.format("62.5 %", "68.8 %"),
    ("sea", "twin_error:verdict_within_1.5x_on_80pct"): _TWIN_REASON.format("50 %", "56.2 %"),
    ("lake", "tidal:verdict_2x_oracle"): (
        "2.21 x the oracle at session 10: the paper's unregularised eq 7 lets a neuron run off "
        "(1.47 x with eq7_speed_prior_factor 10); docs/benchmarks.md, 'eq7_speed_prior_factor: "
        "10 on 11 oceans'"),
}


def verdict_label(passed: bool | None, geometry: str, key: str) -> str:
    """``pass``, ``FAIL``, ``expected fail`` / ``unexpected pass`` for a bar of
    :data:`EXPECTED_FAIL`, or ``n/a`` when the bar could not be judged."""
    if passed is None:
        return "n/a"
    if (geometry, key) in EXPECTED_FAIL:
        return "unexpected pass" if passed else "expected fail"
    return "pass" if passed else "FAIL"


def ocean_seeds(path: Path = SEEDS_FILE) -> dict[str, list[int]]:
    """``{geometry: [flow.random.seed, ...]}`` from the seeds file."""
    data = yaml.safe_load(Path(path).read_text())
    return {name: [int(s) for s in entry["seeds"]] for name, entry in data["geometries"].items()}


def ocean_points(
    seeds: dict[str, list[int]], quick: bool, extra: list[str], out_of_class: bool = True
) -> list[dict[str, object]]:
    """Every point: geometry, ocean label, kind (random | vortex | tidal) and its overrides
    (``out_of_class=False``: the random oceans only)."""
    common = [*(QUICK_OVERRIDES if quick else ()), *extra]
    points = []
    for geometry, values in seeds.items():
        for seed in values[:QUICK_OCEANS] if quick else values:
            overrides = ["flow.truth=random", f"flow.random.seed={seed}", *common]
            points.append({"geometry": geometry, "ocean": f"random-{seed}", "kind": "random",
                           "overrides": overrides})  # fmt: skip
        for kind in OUT_OF_CLASS if out_of_class else ():
            points.append({"geometry": geometry, "ocean": kind, "kind": kind,
                           "overrides": [f"flow.truth={kind}", *common]})  # fmt: skip
    return points


def _point_dir(out: Path, point: dict[str, object]) -> Path:
    return out / "points" / f"{point['geometry']}-{point['ocean']}"


def _reusable(point_dir: Path, hash_: str, code: dict) -> bool:
    try:
        record = json.loads((point_dir / sweep.POINT_RECORD).read_text())
    except (OSError, json.JSONDecodeError):
        return False
    return (record.get("config_hash") == hash_ and record.get("code") == code
            and record.get("result", {}).get("status") == "ok")  # fmt: skip


def recorded_result(point_dir: Path) -> dict:
    """The point's recorded result whatever code wrote it (``--summarise-only``), or status
    "missing" when it has none."""
    try:
        return json.loads((point_dir / sweep.POINT_RECORD).read_text())["result"]
    except (OSError, json.JSONDecodeError, KeyError):
        return {"status": "missing", "reason": "not run", "returncode": None, "wall_s": math.nan}


def run_points(points: list[dict], out: Path, workers: int, force: bool,
               summarise_only: bool = False) -> list[dict]:
    """Run (or reuse) every point's ``estimate-flow`` subprocess; returns one result per point.
    With ``summarise_only`` nothing runs: every point's recorded result is read as it is."""
    code = sweep.code_version()
    tasks, results = [], [None] * len(points)
    for k, point in enumerate(points):
        cfg = load_scenario(str(point["geometry"]), list(point["overrides"]))
        point_dir = _point_dir(out, point)
        hash_ = config_hash(cfg)
        point["config_hash"], point["dir"], point["name"] = hash_, point_dir, cfg.name
        if summarise_only:
            results[k] = recorded_result(point_dir)
            continue
        if not force and _reusable(point_dir, hash_, code):
            results[k] = json.loads((point_dir / sweep.POINT_RECORD).read_text())["result"]
            continue
        args = ["-m", "dtrepro.cli", "estimate-flow", str(point["geometry"])]
        for item in point["overrides"]:
            args += ["--set", item]
        tasks.append((k, {"args": [*args, "--out", str(point_dir)], "dir": str(point_dir),
                          "scenario_dir": str(point_dir / cfg.name), "stages": ["flow"],
                          "config_hash": hash_, "timeout_s": 900.0}))  # fmt: skip

    def one(item: tuple[int, dict]) -> None:
        k, task = item
        result = sweep.run_point(task)
        results[k] = result
        record = {"config_hash": task["config_hash"], "code": code, "result": result,
                  "overrides": points[k]["overrides"]}  # fmt: skip
        (Path(task["dir"]) / sweep.POINT_RECORD).write_text(json.dumps(record, indent=1))
        print(f"{points[k]['geometry']:5s} {points[k]['ocean']:12s} {result['status']} "
              f"{result['wall_s']:.1f} s", flush=True)  # fmt: skip

    with ThreadPoolExecutor(max(1, workers)) as pool:
        list(pool.map(one, tasks))
    return results


def point_metrics(point: dict) -> dict[str, float]:
    """The point's flow metrics (NaN for a missing key, e.g. the oracle before it exists)."""
    path = Path(point["dir"]) / str(point["name"]) / "flow" / "metrics.json"
    try:
        metrics = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        metrics = {}
    values = {key: float(metrics.get(key, math.nan)) for key in METRICS}
    try:  # the random truth's own neuron count P*, as the stage wrote it
        true_alpha = json.loads((path.parent / "alpha.json").read_text())["true"]
    except (OSError, json.JSONDecodeError, KeyError):
        true_alpha = None
    values["true_n_neurons"] = float(len(true_alpha)) if true_alpha else math.nan
    return values


def _quantile(values: list[float], q: float) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return float(np.quantile(finite, q)) if finite else math.nan


def summarise(points: list[dict], rows: list[dict]) -> dict[str, dict]:
    """Per geometry: the random oceans' statistics and each out-of-class field's numbers."""
    summary: dict[str, dict] = {}
    for geometry in dict.fromkeys(p["geometry"] for p in points):
        mine = [r for p, r in zip(points, rows, strict=True) if p["geometry"] == geometry]
        rand = [r for r in mine if r["kind"] == "random" and r["status"] == "ok"]
        e_c = [r["flow.e_c_mean_mps"] for r in rand]
        oracle = [r["flow.oracle_e_c_mean_mps"] for r in rand]
        within = [e <= ORACLE_FACTOR * o for e, o in zip(e_c, oracle, strict=True)
                  if math.isfinite(o)]  # fmt: skip
        ratio = [e / o for e, o in zip(e_c, oracle, strict=True) if math.isfinite(o) and o > 0]
        relative = [r["flow.e_c_mean_mps"] / r["flow.true_speed_mean_mps"] for r in rand]
        share = (sum(within) / len(within)) if within else math.nan
        # the same rule against the floor max(oracle, the estimate's own standard error): the
        # oracle is noise-free, so this says whether the estimate is within 1.5 x of what the
        # family could do or of what the data's noise leaves, whichever is larger
        floor = [r["flow.estimate_over_floor"] <= ORACLE_FACTOR for r in rand
                 if math.isfinite(r["flow.estimate_over_floor"])]
        to_base = [r["flow.e_c_mean_mps"] / r["flow.baseline_e_c_mean_mps"] for r in rand]
        # against the data floor max(oracle, eq 7 on the same data from the oracle's alpha):
        # within 1.5 x of what the family could do or of what these noisy data and this twin
        # define in the best noise-free basin, whichever is larger; search_loss: eq 7's own
        # residual is lower at the floor (a basin the start missed)
        data_floor = [r["flow.estimate_over_data_floor"] <= ORACLE_FACTOR for r in rand
                      if math.isfinite(r["flow.estimate_over_data_floor"])]
        search = [r["flow.search_loss"] == 1 for r in rand if r["flow.search_loss"] >= 0]
        # P̂ against the ocean's own P* (the same when n_neurons is "known"; "select" chooses)
        orders = [(r["flow.selected_n_neurons"], r.get("true_n_neurons", math.nan))
                  for r in rand]
        orders = [(p, t) for p, t in orders if math.isfinite(p) and math.isfinite(t)]
        entry = {
            "random_n": sum(r["kind"] == "random" for r in mine),
            "random_ok": len(rand),
            "random_with_oracle": len(within),
            "fraction_within_1.5x_oracle": share,
            # the rule judged on every random ocean of the geometry (a failed point
            # counts against it): share of all n within 1.5 x, >= 90 %
            "verdict_1.5x_oracle_on_90pct": bool(
                sum(within) >= ORACLE_SHARE * sum(r["kind"] == "random" for r in mine)
            ) if within else None,
            "fraction_within_1.5x_floor": (sum(floor) / len(floor)) if floor else math.nan,
            "random_with_floor": len(floor),
            "fraction_within_1.5x_data_floor": (sum(data_floor) / len(data_floor))
            if data_floor else math.nan,
            "random_with_data_floor": len(data_floor),
            "verdict_1.5x_data_floor_on_90pct": bool(
                sum(data_floor) >= ORACLE_SHARE * sum(r["kind"] == "random" for r in mine)
            ) if data_floor else None,
            "e_c_over_data_floor_median": _quantile(
                [r["flow.estimate_over_data_floor"] for r in rand], 0.5),
            "e_c_over_data_floor_p90": _quantile(
                [r["flow.estimate_over_data_floor"] for r in rand], 0.9),
            "fraction_search_loss": (sum(search) / len(search)) if search else math.nan,
            "e_c_over_floor_median": _quantile([r["flow.estimate_over_floor"] for r in rand], 0.5),
            "e_c_over_floor_p90": _quantile([r["flow.estimate_over_floor"] for r in rand], 0.9),
            "e_c_over_oracle_median": _quantile(ratio, 0.5),
            "e_c_over_oracle_p90": _quantile(ratio, 0.9),
            "oracle_over_speed_median": _quantile(
                [r["flow.oracle_e_c_mean_mps"] / r["flow.true_speed_mean_mps"] for r in rand], 0.5),
            "e_c_over_speed_median": _quantile(relative, 0.5),
            "e_c_over_speed_p90": _quantile(relative, 0.9),
            "e_c_over_baseline_median": _quantile(to_base, 0.5),
            "fraction_e_c_below_speed": (sum(v < 1.0 for v in relative) / len(relative))
            if relative else math.nan,
            "iterations_median": _quantile([r["flow.iterations"] for r in rand], 0.5),
            "iterations_max": max((r["flow.iterations"] for r in rand), default=math.nan),
            "selected_n_neurons_median": _quantile([p for p, _ in orders], 0.5),
            "fraction_selected_equals_true": (sum(p == t for p, t in orders) / len(orders))
            if orders else math.nan,
            "fraction_selected_below_true": (sum(p < t for p, t in orders) / len(orders))
            if orders else math.nan,
        }
        for r in mine:
            if r["kind"] in OUT_OF_CLASS:
                e, o, b = (r[k] for k in ("flow.e_c_mean_mps", "flow.oracle_e_c_mean_mps",
                                          "flow.baseline_e_c_mean_mps"))  # fmt: skip
                f = r["flow.data_floor_e_c_mean_mps"]
                entry[r["kind"]] = {"status": r["status"], "e_c_mps": e, "oracle_e_c_mps": o,
                                    "data_floor_e_c_mps": f,
                                    "e_c_over_data_floor": r["flow.estimate_over_data_floor"],
                                    "verdict_2x_data_floor": bool(
                                        r["flow.estimate_over_data_floor"] <= OUT_OF_CLASS_FACTOR)
                                    if math.isfinite(r["flow.estimate_over_data_floor"])
                                    else None,
                                    "e_c_over_oracle": e / o, "baseline_over_e_c": b / e,
                                    "verdict_2x_oracle": bool(e <= OUT_OF_CLASS_FACTOR * o)
                                    if math.isfinite(e) and math.isfinite(o) else None,
                                    "speed_mean_mps": r["flow.true_speed_mean_mps"],
                                    "iterations": r["flow.iterations"]}  # fmt: skip
        entry["calibration"] = calibration_summary(mine)
        summary[geometry] = entry
    return summary


def calibration_summary(rows: list[dict]) -> dict:
    """Issue 27's calibration of σ̂ over a geometry's points: the random oceans' median share of
    grid points with |v̂ − v| <= 2σ̂ (bar: >= 85 %), every point's mean σ̂ / e_c (bar: none
    below 0.2, random and out of class alike) and the identifiable share."""
    ok = [r for r in rows if r["status"] == "ok"
          and math.isfinite(r["flow.calibration_within_2sigma_share"])]
    rand = [r for r in ok if r["kind"] == "random"]
    shares = [r["flow.calibration_within_2sigma_share"] for r in rand]
    ratios = [r["flow.sigma_over_e_c"] for r in ok]
    median = _quantile(shares, 0.5)
    return {
        "n": len(ok),
        "random_share_within_2sigma_median": median,
        "random_share_within_2sigma_p10": _quantile(shares, 0.1),
        "verdict_share_median_85pct": bool(median >= CALIBRATION_SHARE) if shares else None,
        "sigma_over_e_c_min": min(ratios, default=math.nan),
        "sigma_over_e_c_median": _quantile(ratios, 0.5),
        "overconfident": [r["ocean"] for r in ok if r["flow.sigma_over_e_c"] < OVERCONFIDENCE],
        "verdict_never_5x_overconfident": (all(v >= OVERCONFIDENCE for v in ratios)
                                           if ratios else None),
        "two_sigma_below_e_c": [r["ocean"] for r in ok if r["flow.sigma_over_e_c"] < COVERS_E_C],
        "identifiable_share_median": _quantile([r["flow.identifiable_share"] for r in ok], 0.5),
        "e_c_identifiable_over_e_c_median": _quantile(
            [r["flow.e_c_identifiable_mean_mps"] / r["flow.e_c_mean_mps"] for r in ok], 0.5),
    }


def twin_error_summary(rows: list[dict], reference: list[dict]) -> dict:
    """Issue 27's model-error bar over a geometry's random oceans: this run's e_c against the
    ``reference`` run's on the same ocean (e.g. a ±5 % twin against the exact one): the share
    within :data:`TWIN_ERROR_FACTOR` (bar: >= :data:`TWIN_ERROR_SHARE`) and the ratios."""
    ref = {r["ocean"]: r["flow.e_c_mean_mps"] for r in reference
           if r["kind"] == "random" and r["status"] == "ok"}
    pairs = [(r["ocean"], r["flow.e_c_mean_mps"] / ref[r["ocean"]]) for r in rows
             if r["kind"] == "random" and r["status"] == "ok" and r["ocean"] in ref]
    ratios = [q for _, q in pairs]
    within = [q <= TWIN_ERROR_FACTOR for q in ratios]
    share = sum(within) / len(within) if within else math.nan
    return {
        "n": len(pairs),
        "share_within_1.5x": share,
        "verdict_within_1.5x_on_80pct": bool(share >= TWIN_ERROR_SHARE) if within else None,
        "ratio_median": _quantile(ratios, 0.5),
        "ratio_max": max(ratios, default=math.nan),
        "outside": [ocean for ocean, q in pairs if q > TWIN_ERROR_FACTOR],
    }


def read_points(out: Path) -> list[dict]:
    """The rows of a finished run's ``points.csv`` (numbers as floats)."""
    with open(out / "points.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    for row in rows:
        for key in METRICS:
            row[key] = float(row[key]) if row.get(key) not in (None, "") else math.nan
    return rows


def expected_failures(summary: dict[str, dict]) -> list[str]:
    """One line per bar of :data:`EXPECTED_FAIL` in the summary: its label and reason."""
    lines = []
    for (geometry, key), reason in EXPECTED_FAIL.items():
        entry = summary.get(geometry, {})
        *field, name = key.split(":")
        entry = entry.get(field[0], {}) if field else entry
        if name in entry:
            lines.append(f"- {geometry} `{key}`: {verdict_label(entry[name], geometry, key)} "
                         f"({reason})")
    return lines


def _fmt(value: float, digits: int = 3) -> str:
    return "n/a" if not math.isfinite(value) else f"{value:.{digits}g}"


def _share(fraction: float, n: int) -> str:
    return "n/a" if not math.isfinite(fraction) else f"{fraction:.0%} of {n}"


def _sections(summary: dict[str, dict], key: str) -> list[tuple[str, dict]]:
    """(geometry, its ``key`` entry) for the geometries whose summary has one."""
    return [(geometry, s[key]) for geometry, s in summary.items() if s.get(key)]


def markdown(summary: dict[str, dict], title: str) -> str:
    """The two tables of the benchmark as markdown."""
    lines = [f"### {title}", "", "Random in-class oceans (e_c on the flow stage's grid over the "
             "operating region):", "",
             "| geometry | ok / n | e_c <= 1.5 x oracle (bar: >= 90 %) | e_c / oracle: median "
             "| p90 | e_c / mean speed: median | p90 | oracle / mean speed: median "
             "| e_c < mean speed (of ok) | e_c / baseline: median "
             "| eq-7 iterations: median, max | e_c <= 1.5 x max(oracle, se) "
             "| e_c / max(oracle, se): median, p90 | e_c <= 1.5 x max(oracle, data floor) "
             "| e_c / max(oracle, data floor): median, p90 | search loss "
             "| P̂: median, = P*, < P* |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for geometry, s in summary.items():
        frac = s["fraction_within_1.5x_oracle"]
        verdict = verdict_label(s["verdict_1.5x_oracle_on_90pct"], geometry,
                                "verdict_1.5x_oracle_on_90pct")
        floor_verdict = verdict_label(s["verdict_1.5x_data_floor_on_90pct"], geometry,
                                      "verdict_1.5x_data_floor_on_90pct")
        within = "n/a (no oracle)" if not math.isfinite(frac) else (
            f"{frac:.0%} of {s['random_with_oracle']}: {verdict}")
        lines.append(
            f"| {geometry} | {s['random_ok']} / {s['random_n']} | {within} "
            f"| {_fmt(s['e_c_over_oracle_median'])} | {_fmt(s['e_c_over_oracle_p90'])} "
            f"| {_fmt(s['e_c_over_speed_median'])} | {_fmt(s['e_c_over_speed_p90'])} "
            f"| {_fmt(s['oracle_over_speed_median'])} "
            f"| {_fmt(100 * s['fraction_e_c_below_speed'], 3)} % "
            f"| {_fmt(s['e_c_over_baseline_median'])} "
            f"| {_fmt(s['iterations_median'])}, {_fmt(s['iterations_max'])} "
            f"| {_share(s['fraction_within_1.5x_floor'], s['random_with_floor'])} "
            f"| {_fmt(s['e_c_over_floor_median'])}, {_fmt(s['e_c_over_floor_p90'])} "
            f"| {_share(s['fraction_within_1.5x_data_floor'], s['random_with_data_floor'])}: "
            f"{floor_verdict} "
            f"| {_fmt(s['e_c_over_data_floor_median'])}, {_fmt(s['e_c_over_data_floor_p90'])} "
            f"| {_share(s['fraction_search_loss'], s['random_ok'])} "
            f"| {_fmt(s['selected_n_neurons_median'])}, "
            f"{_fmt(100 * s['fraction_selected_equals_true'], 3)} %, "
            f"{_fmt(100 * s['fraction_selected_below_true'], 3)} % |"
        )
    lines += ["", "Out of class (matched to the scenario's ADCP reading):", "",
              "| geometry | field | e_c (m/s) | oracle e_c (m/s) | e_c / oracle "
              "| e_c <= 2 x oracle | data floor e_c (m/s) | e_c <= 2 x max(oracle, data floor) "
              "| baseline / e_c | mean speed (m/s) | iterations |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for geometry, s in summary.items():
        for kind in OUT_OF_CLASS:
            r = s.get(kind)
            if r is None:
                continue
            verdict = verdict_label(r["verdict_2x_oracle"], geometry, f"{kind}:verdict_2x_oracle")
            floor_verdict = verdict_label(r["verdict_2x_data_floor"], geometry,
                                          f"{kind}:verdict_2x_data_floor")
            lines.append(
                f"| {geometry} | {kind} | {_fmt(r['e_c_mps'])} | {_fmt(r['oracle_e_c_mps'])} "
                f"| {_fmt(r['e_c_over_oracle'])} | {verdict} | {_fmt(r['data_floor_e_c_mps'])} "
                f"| {floor_verdict} | {_fmt(r['baseline_over_e_c'])} "
                f"| {_fmt(r['speed_mean_mps'])} | {_fmt(r['iterations'])} |"
            )
    lines += ["", "Calibration of the predictive σ̂ (every ok point; random: the in-class oceans):",
              "", "| geometry | points | random: share |v̂ − v| <= 2σ̂, median (bar >= 85 %) | p10 "
              "| mean σ̂ / e_c: min (bar >= 0.2), median | below 0.2 | identifiable share: median "
              "| e_c identifiable / e_c: median | 2σ̂ < e_c (mean) |",
              "|---|---|---|---|---|---|---|---|---|"]
    for geometry, c in _sections(summary, "calibration"):
        share = verdict_label(c["verdict_share_median_85pct"], geometry, "calibration_share")
        never = verdict_label(c["verdict_never_5x_overconfident"], geometry, "overconfidence")
        lines.append(
            f"| {geometry} | {c['n']} | {_fmt(100 * c['random_share_within_2sigma_median'])} %: "
            f"{share} | {_fmt(100 * c['random_share_within_2sigma_p10'])} % "
            f"| {_fmt(c['sigma_over_e_c_min'])}: {never}, {_fmt(c['sigma_over_e_c_median'])} "
            f"| {', '.join(c['overconfident']) or 'none'} "
            f"| {_fmt(100 * c['identifiable_share_median'])} % "
            f"| {_fmt(c['e_c_identifiable_over_e_c_median'])} "
            f"| {len(c['two_sigma_below_e_c'])} of {c['n']}: "
            f"{', '.join(c['two_sigma_below_e_c']) or 'none'} |")
    if _sections(summary, "twin_error"):
        lines += ["", "Against the reference run (--against): e_c on the same random ocean, this "
                  "run over the reference's:", "",
                  "| geometry | oceans | within 1.5 x (bar >= 80 %) | ratio: median, max "
                  "| outside 1.5 x |", "|---|---|---|---|---|"]
        for geometry, t in _sections(summary, "twin_error"):
            verdict = verdict_label(t["verdict_within_1.5x_on_80pct"], geometry,
                                    "twin_error:verdict_within_1.5x_on_80pct")
            lines.append(f"| {geometry} | {t['n']} | {_fmt(100 * t['share_within_1.5x'])} %: "
                         f"{verdict} | {_fmt(t['ratio_median'])}, {_fmt(t['ratio_max'])} "
                         f"| {', '.join(t['outside']) or 'none'} |")
    marked = expected_failures(summary)
    if marked:
        lines += ["", "Bars marked as not reproducing (they do not count as FAIL):", "", *marked]
    return "\n".join(lines) + "\n"


def write_outputs(out: Path, points: list[dict], rows: list[dict], summary: dict, md: str) -> None:
    """points.csv (one row per point), summary.json and summary.md in ``out``."""
    columns = ["geometry", "ocean", "kind", "status", "reason", "wall_s", *METRICS]
    with open(out / "points.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, columns, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    (out / "summary.json").write_text(json.dumps(summary, indent=1, sort_keys=True) + "\n")
    (out / "summary.md").write_text(md)


def main(argv: list[str] | None = None) -> dict[str, dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="CI profile: 3 oceans, 20 s survey")
    parser.add_argument("--workers", type=int, default=1, help="points run at the same time")
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "bench" / "flow_oceans")
    parser.add_argument("--seeds-file", type=Path, default=SEEDS_FILE)
    parser.add_argument("--geometry", action="append", default=None,
                        help="only this geometry (repeatable)")  # fmt: skip
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        help="config override key.path=value for every point (repeatable)")
    parser.add_argument("--random-only", action="store_true",
                        help="skip the out-of-class fields (vortex, tidal)")
    parser.add_argument("--against", type=Path, default=None,
                        help="a finished run's --out: compare e_c ocean by ocean (e.g. an exact "
                        "twin's run against this one's twin errors)")
    parser.add_argument("--force", action="store_true", help="rerun finished points")
    parser.add_argument("--summarise-only", action="store_true",
                        help="run nothing: tabulate the points recorded in --out (any code)")
    args = parser.parse_args(argv)
    seeds = ocean_seeds(args.seeds_file)
    if args.geometry:
        seeds = {g: seeds[g] for g in args.geometry}
    points = ocean_points(seeds, args.quick, args.overrides, not args.random_only)
    args.out.mkdir(parents=True, exist_ok=True)
    results = run_points(points, args.out, args.workers, args.force, args.summarise_only)
    rows = [{**{k: p[k] for k in ("geometry", "ocean", "kind")}, **r, **point_metrics(p)}
            for p, r in zip(points, results, strict=True)]  # fmt: skip
    summary = summarise(points, rows)
    if args.against is not None:
        reference = read_points(args.against)
        for geometry, entry in summary.items():
            entry["twin_error"] = twin_error_summary(
                [r for r in rows if r["geometry"] == geometry],
                [r for r in reference if r["geometry"] == geometry])
    title = "flow on random and out-of-class oceans" + (" (quick)" if args.quick else "")
    if args.overrides:
        title += f" ({', '.join(args.overrides)})"
    md = markdown(summary, title)
    write_outputs(args.out, points, rows, summary, md)
    print("\n" + md)
    return summary


if __name__ == "__main__":
    main()
