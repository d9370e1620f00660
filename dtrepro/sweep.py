"""Sweeps: many pipeline runs (points) over seeds and config keys, on local processes or Dask.

A *point* is one ``dtrepro run SCENARIO --seed S --set k=v ... --out POINT_DIR`` executed as a
subprocess (the CLI is the stable interface: a killed worker loses only its point, and the bytes
of a point do not depend on the executor that ran it). This module computes no science: it
expands a sweep file into points, validates every point's config before anything runs, runs the
points, reuses finished ones, and tabulates the points' ``metrics.json`` files and threshold
verdicts (:func:`dtrepro.check.evaluate`).

The sweep file (YAML; unknown keys are errors)
----------------------------------------------
``name``
    Slug (letters, digits, ``-``, ``_``); the outputs go to ``OUT/sweeps/<name>/``.
``scenarios``
    List of scenario names (``pool``, ``lake``, ``sea``) or scenario YAML paths (a relative path
    is read relative to the sweep file, then to the working directory).
``seeds``
    A list of root seeds, or ``{first: F, count: C}`` for ``F, F+1, ..., F+C-1``. Omitted: each
    scenario's own config seed.
``set``
    List of ``key.path=value`` overrides applied to every point (as ``dtrepro run --set``).
``grid``
    Mapping key path -> non-empty list of values; the points take the Cartesian product.
``random``
    ``count`` draws (``seed``, required: their generator's seed, so the draws repeat) of the key
    paths given beside them, each with a distribution ``{uniform: [lo, hi]}``,
    ``{loguniform: [lo, hi]}`` (0 < lo) or ``{choice: [v1, v2, ...]}``. Combined with ``grid``
    by the Cartesian product.
``cases``
    List of override lists, e.g. ``[[], ["energy.T_b_reading=factor"], ["comm.sync_s=2.0"]]``: one
    group of points per case (one-at-a-time switches such as the paper's readings; ``[]`` is the
    unchanged scenario). Combined with ``grid`` and ``random`` by the Cartesian product.
``timeout_s``
    Per-point wall-time limit in seconds (default 900); a point over it is ``timeout``.
``figures``
    Default true: every point draws its run's figures; false runs the points with
    ``--no-figures`` (``dtrepro figures`` draws them later from the artifacts).
``share_upstream``
    Default true: the points of one (scenario, seed) run after the first of them and copy its
    upstream stages whose outputs belong to them (``dtrepro run --reuse-from``: e.g. the flow
    estimate and topology of points that differ only in ``comm``); false runs every stage of
    every point.
``bars``
    Bars of the sweep itself, ``[{metric, op, bound}, ...]`` as in a scenario file, judged on
    every point beside the scenario's own thresholds (e.g. a looser bar that an acceptance sets
    for a harder channel); their ``points.csv`` columns are ``pass:<metric> <op> <bound>``.

Every point is ``scenario x seed x case x grid assignment x random draw``. Its id is a stable
12-hex-digit hash of (scenario, seed, sorted overrides). Key paths and values are validated by
loading every (scenario, overrides) pair through :func:`dtrepro.config.load_scenario` before
the first point runs; a bad sweep file raises :class:`SweepError` with one line naming the sweep
key.

Outputs (``OUT/sweeps/<name>/``)
--------------------------------
``points/<point-id>/``
    The point's ``--out`` (``<scenario>/...`` with its manifest), ``point.json`` (what it was run
    from: scenario, seed, overrides, config hash, code version, status) and ``stderr.log``.
``points.csv``
    One row per point in expansion order: ``point, scenario, seed, status, reason, wall_s, dir``,
    then ``set:<key.path>`` (the override as YAML text; empty where the point does not override
    the key), ``m:<stage>:<key>`` (every metric of every ``metrics.json``; stage = its folder
    relative to the scenario directory) and ``pass:<threshold metric>`` (1, 0, or empty when the
    metric is missing). ``status`` is ``ok`` (exit 0, or exit 1 = a threshold failed, with a
    complete manifest), ``failed`` (``reason``: the last stderr line) or ``timeout``.
``summary.csv``
    Long format: ``scenario, group, n_points, n_ok, column, mean, std, p5, p50, p95, pass_rate``;
    ``group`` is the swept assignment ``k1=v1;k2=v2`` (``""`` when only seeds vary); ``m:`` rows
    carry the statistics over the ok points (std with ddof = 1), ``pass:`` rows the pass rate.
``sweep.json``
    The resolved sweep file, the executor, the code version, the start and end times (UTC).

Reuse: a point whose ``point.json`` says ``ok`` for the same config hash and code version (git
commit, dirty-tree diff hash, package version) and whose manifest lists every stage of the
pipeline is not rerun; ``force=True`` reruns every point. A rerun therefore resumes a sweep:
finished points are reused, failed and timed-out ones run again.
"""

from __future__ import annotations

import csv
import hashlib
import io
import itertools
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from dtrepro.config import ConfigError, Scenario, config_hash, load_scenario
from dtrepro.context import yaml_text

DEFAULT_TIMEOUT_S = 900.0
POINT_RECORD = "point.json"
POINT_STDERR = "stderr.log"
PINNED_ENV = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "DTREPRO_FIGURE_WORKERS": "1",
}
SLUG = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]*$")
FIXED_COLUMNS = ("point", "scenario", "seed", "status", "reason", "wall_s", "dir")


class SweepError(ValueError):
    """A sweep file, option or scheduler that cannot be used; the message is one line."""


# --------------------------------------------------------------------------- the sweep file
class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class SeedRange(_Strict):
    """``{first, count}``: the seeds ``first, first + 1, ..., first + count - 1``."""

    first: int = Field(ge=0)
    count: int = Field(ge=1)


Bounds = Annotated[list[float], Field(min_length=2, max_length=2)]


class Uniform(_Strict):
    uniform: Bounds

    @field_validator("uniform")
    @classmethod
    def _ordered(cls, v: list[float]) -> list[float]:
        if not all(math.isfinite(b) for b in v) or v[0] > v[1]:
            raise ValueError("bounds must be finite numbers [lo, hi] with lo <= hi")
        return v


class LogUniform(_Strict):
    loguniform: Bounds

    @field_validator("loguniform")
    @classmethod
    def _positive(cls, v: list[float]) -> list[float]:
        if not all(math.isfinite(b) for b in v) or not 0 < v[0] <= v[1]:
            raise ValueError("bounds must be finite numbers [lo, hi] with 0 < lo <= hi")
        return v


class Choice(_Strict):
    choice: list[Any] = Field(min_length=1)


Distribution = Uniform | LogUniform | Choice
DISTRIBUTIONS: dict[str, type[_Strict]] = {
    "uniform": Uniform,
    "loguniform": LogUniform,
    "choice": Choice,
}


class RandomDraws(_Strict):
    """``count`` seeded draws of the key paths in ``draws`` (written beside count and seed)."""

    count: int = Field(ge=1)
    seed: Annotated[int, Field(ge=0, description="seed of the draws' generator (required)")]
    draws: dict[str, Distribution] = Field(min_length=1)

    @model_validator(mode="before")
    @classmethod
    def _gather_key_paths(cls, data: Any) -> Any:
        if not isinstance(data, dict) or "draws" in data:
            return data
        keys = {k: v for k, v in data.items() if k in ("count", "seed")}
        return {**keys, "draws": {k: v for k, v in data.items() if k not in keys}}

    @field_validator("draws", mode="before")
    @classmethod
    def _distributions(cls, v: Any) -> Any:
        if not isinstance(v, dict) or not v:
            raise ValueError("no key path to draw (give key.path: {uniform: [lo, hi]})")
        out = {}
        for key, dist in v.items():
            kind = next(iter(dist)) if isinstance(dist, dict) and len(dist) == 1 else None
            if kind not in DISTRIBUTIONS:
                raise ValueError(
                    f"{key}: expected {{uniform: [lo, hi]}}, {{loguniform: [lo, hi]}} or "
                    "{choice: [values]}"
                )
            try:
                out[key] = DISTRIBUTIONS[kind].model_validate(dist)
            except ValidationError as exc:
                first = exc.errors()[0]
                msg = first["msg"].removeprefix("Value error, ")
                raise ValueError(f"{key}.{kind}: {msg} (got {dist[kind]!r})") from None
        return out


class SweepThreshold(_Strict):
    """A bar of the sweep itself (``bars``), judged on every point beside its scenario's
    own thresholds: ``metric op bound`` as in a scenario file."""

    metric: str
    op: Literal["<=", "<", ">=", ">"]
    bound: Annotated[float, Field(allow_inf_nan=False)]

    @property
    def column(self) -> str:
        """Its ``points.csv`` column: ``pass:<metric> <op> <bound>`` (a scenario threshold's
        column is ``pass:<metric>``)."""
        return f"pass:{self.metric} {self.op} {self.bound:g}"


class SweepFile(_Strict):
    """The sweep file; see the module docstring for every key."""

    name: str
    scenarios: list[str] = Field(min_length=1)
    seeds: list[Annotated[int, Field(ge=0)]] | SeedRange | None = None
    set: list[str] = []
    grid: dict[str, list[Any]] = {}
    random: RandomDraws | None = None
    cases: list[list[str]] = Field(default_factory=lambda: [[]], min_length=1)
    timeout_s: float = Field(DEFAULT_TIMEOUT_S, gt=0, allow_inf_nan=False)
    bars: list[SweepThreshold] = []
    share_upstream: bool = True
    figures: bool = True

    @field_validator("name")
    @classmethod
    def _slug(cls, v: str) -> str:
        if not SLUG.match(v):
            raise ValueError(f"{v!r} is not a slug (letters, digits, '-', '_')")
        return v

    @field_validator("seeds")
    @classmethod
    def _some_seeds(cls, v: Any) -> Any:
        if isinstance(v, list) and not v:
            raise ValueError("empty list of seeds")
        return v

    @field_validator("grid")
    @classmethod
    def _non_empty(cls, v: dict[str, list[Any]]) -> dict[str, list[Any]]:
        for key, values in v.items():
            if not values:
                raise ValueError(f"{key}: empty list of values")
        return v

    @field_validator("set")
    @classmethod
    def _assignments(cls, v: list[str]) -> list[str]:
        for item in v:
            _split_assignment(item)
        return v

    @field_validator("cases")
    @classmethod
    def _case_assignments(cls, v: list[list[str]]) -> list[list[str]]:
        for case in v:
            for item in case:
                _split_assignment(item)
        return v

    @model_validator(mode="after")
    def _grid_given_non_empty(self) -> SweepFile:
        if "grid" in self.model_fields_set and not self.grid:
            raise ValueError("grid: empty (give key.path: [values] or leave grid out)")
        return self

    def seed_list(self) -> list[int | None]:
        """The seeds of every scenario (``[None]``: each scenario's config seed)."""
        if self.seeds is None:
            return [None]
        if isinstance(self.seeds, SeedRange):
            return list(range(self.seeds.first, self.seeds.first + self.seeds.count))
        return list(self.seeds)


class _NumberLoader(yaml.SafeLoader):
    """YAML 1.1 loader that also reads ``1e-3`` (no dot) as a number, as YAML 1.2 does."""


_NumberLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.VERBOSE,
    ),
    list("-+0123456789."),
)


def _split_assignment(item: str) -> tuple[str, str]:
    """``key.path=value`` -> (key path, the value re-written by :func:`yaml_text`)."""
    if not isinstance(item, str) or "=" not in item or not item.split("=", 1)[0].strip():
        raise ValueError(f"{item!r}: expected key.path=value")
    key, raw = item.split("=", 1)
    try:
        value = yaml.load(raw, Loader=_NumberLoader)  # noqa: S506 - a SafeLoader
    except yaml.YAMLError:
        raise ValueError(f"{item!r}: cannot parse the value as YAML") from None
    return key.strip(), yaml_text(value)


def _format_validation(err: ValidationError) -> str:
    """The first error as ``dotted.key: message`` (a validator's ``key: ...`` joins the path)."""
    first = err.errors()[0]
    parts = [str(p) for p in first["loc"] if str(p) != "draws"]
    msg = "unknown key" if first["type"] == "extra_forbidden" else first["msg"]
    msg = msg.removeprefix("Value error, ")
    head, sep, tail = msg.partition(": ")
    if first["type"] == "value_error" and sep and " " not in head and not head.startswith("'"):
        parts, msg = [*parts, head], tail
    return f"{'.'.join(parts) or '<root>'}: {msg}"


def load_sweep(path: Path | str) -> SweepFile:
    """Read and validate a sweep file; :class:`SweepError` (one line) on any problem."""
    path = Path(path)
    try:
        data = yaml.load(path.read_text(encoding="utf-8"), Loader=_NumberLoader)  # noqa: S506
    except OSError as exc:
        raise SweepError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise SweepError(f"{path}: not valid YAML ({exc.__class__.__name__})") from None
    if not isinstance(data, dict):
        raise SweepError(f"{path}: top level must be a mapping of sweep keys")
    try:
        return SweepFile.model_validate(data)
    except ValidationError as exc:
        raise SweepError(f"{path}: {_format_validation(exc)}") from None


# --------------------------------------------------------------------------- points
@dataclass(frozen=True)
class Point:
    """One pipeline run: a scenario, a seed and the overrides (``set`` first, then swept)."""

    scenario: str
    seed: int
    overrides: tuple[str, ...]
    swept: tuple[tuple[str, str], ...]
    origins: tuple[str, ...] = field(compare=False)
    cfg: Scenario = field(compare=False, repr=False)

    @property
    def id(self) -> str:
        """Stable short hash of (scenario, seed, sorted overrides)."""
        key = json.dumps([self.scenario, self.seed, sorted(self.overrides)])
        return hashlib.sha256(key.encode()).hexdigest()[:12]

    @property
    def group(self) -> str:
        """The swept assignment ``k1=v1;k2=v2`` (``""`` when only seeds vary)."""
        return ";".join(f"{k}={v}" for k, v in self.swept)

    def assignments(self) -> dict[str, str]:
        """Every overridden key path -> its value as YAML text (the last one wins)."""
        return dict(_split_assignment(item) for item in self.overrides)


def _random_assignments(spec: RandomDraws | None) -> list[list[tuple[str, str, str]]]:
    """``count`` draws, each ``[(key, yaml text, origin), ...]`` in sorted key order."""
    if spec is None:
        return [[]]
    import numpy as np

    rng = np.random.default_rng(spec.seed)
    draws = []
    for _ in range(spec.count):
        one = []
        for key in sorted(spec.draws):
            dist = spec.draws[key]
            if isinstance(dist, Uniform):
                value: Any = float(rng.uniform(*dist.uniform))
            elif isinstance(dist, LogUniform):
                lo, hi = (math.log(b) for b in dist.loguniform)
                value = float(math.exp(rng.uniform(lo, hi)))
            else:
                value = dist.choice[int(rng.integers(len(dist.choice)))]
            one.append((key, yaml_text(value), f"random.{key}"))
        draws.append(one)
    return draws


def _swept_assignments(sweep: SweepFile) -> list[list[tuple[str, str, str]]]:
    """Every combination of case x grid x random draw as ``[(key, yaml text, origin), ...]``."""
    cases = [
        [(*_split_assignment(item), f"cases.{c}") for item in case]
        for c, case in enumerate(sweep.cases)
    ]
    grid_axes = [
        [(key, yaml_text(v), f"grid.{key}") for v in values] for key, values in sweep.grid.items()
    ]
    grids = [list(combo) for combo in itertools.product(*grid_axes)]
    draws = _random_assignments(sweep.random)
    return [c + g + r for c in cases for g in grids for r in draws]


def resolve_scenario(name: str, sweep_file: Path | None) -> str:
    """A scenario name unchanged, or a YAML path resolved against the sweep file's folder."""
    p = Path(name)
    if p.suffix not in (".yaml", ".yml") or p.is_absolute() or sweep_file is None:
        return name
    beside = Path(sweep_file).parent / p
    return str(beside) if beside.is_file() else name


def expand(sweep: SweepFile, sweep_file: Path | None = None) -> list[Point]:
    """Every point of the sweep, validated: ``scenario x case x grid x draw x seed``.

    Each distinct (scenario, overrides) pair is loaded once through
    :func:`dtrepro.config.load_scenario`; a :class:`ConfigError` becomes a :class:`SweepError`
    naming the sweep keys involved. Raises on duplicate points (the same overrides twice).
    """
    fixed = [(*_split_assignment(item), "set") for item in sweep.set]
    points: list[Point] = []
    for scenario in sweep.scenarios:
        source = resolve_scenario(scenario, sweep_file)
        for swept in _swept_assignments(sweep):
            overrides = tuple(f"{k}={v}" for k, v, _ in fixed + swept)
            origins = tuple(dict.fromkeys(o for *_, o in fixed + swept))
            base = _load_point_config(source, overrides, origins, scenario)
            for seed in sweep.seed_list():
                cfg = base if seed is None else base.model_copy(update={"seed": seed})
                swept_pairs = tuple((k, v) for k, v, _ in swept)
                points.append(Point(source, cfg.seed, overrides, swept_pairs, origins, cfg))
    ids = [p.id for p in points]
    if len(set(ids)) != len(ids):
        dup = next(p for p in points if ids.count(p.id) > 1)
        raise SweepError(
            f"the sweep names the same point twice ({dup.scenario}, seed {dup.seed}, "
            f"{dup.group or 'no swept keys'}): check cases, grid and seeds"
        )
    return points


def _load_point_config(
    source: str, overrides: Sequence[str], origins: Sequence[str], label: str
) -> Scenario:
    """The scenario with the overrides (config seed); a ConfigError names the sweep keys."""
    try:
        return load_scenario(source, list(overrides))
    except ConfigError as exc:
        where = ", ".join(origins) or "scenarios"
        message = " ".join(str(exc).split())
        raise SweepError(f"{where} (scenario {label}): {message}") from None


# --------------------------------------------------------------------------- running one point
def code_version() -> dict[str, Any]:
    """What the points are computed by (:func:`dtrepro.runner.code_version`)."""
    from dtrepro.runner import code_version as runner_code_version

    return runner_code_version()


def pipeline_stages(cfg: Scenario) -> tuple[str, ...]:
    """The stages ``dtrepro run`` executes for ``cfg`` (every one must be in a point's manifest)."""
    from dtrepro import stages

    order = getattr(stages, "pipeline", None)
    return tuple(order(cfg)) if callable(order) else tuple(stages.PIPELINE)


def manifest_complete(scenario_dir: Path, hash_: str, stages: Iterable[str]) -> bool:
    """True if ``scenario_dir/manifest.json`` is of config hash ``hash_`` and lists ``stages``."""
    try:
        manifest = json.loads((Path(scenario_dir) / "manifest.json").read_text())
    except (OSError, json.JSONDecodeError):
        return False
    if not isinstance(manifest, dict) or manifest.get("config_hash") != hash_:
        return False
    recorded = manifest.get("stages", {})
    return isinstance(recorded, dict) and all(stage in recorded for stage in stages)


def point_arguments(point: Point, out: Path) -> list[str]:
    """The arguments of a point's ``python -m dtrepro.cli run SCENARIO --seed S --set ...``."""
    args = ["-m", "dtrepro.cli", "run", point.scenario, "--seed", str(point.seed)]
    for item in point.overrides:
        args += ["--set", item]
    return [*args, "--out", str(out)]


def point_environment() -> dict[str, str]:
    """The environment of a point: BLAS and figure drawing pinned to one thread."""
    env = dict(os.environ)
    env.update(PINNED_ENV)
    root = str(Path(__file__).resolve().parent.parent)
    paths = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
    env["PYTHONPATH"] = os.pathsep.join([root, *[p for p in paths if p != root]])
    return env


def _last_line(text: str) -> str:
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    return lines[-1][:300] if lines else ""


def run_point(task: Mapping[str, Any]) -> dict[str, Any]:
    """Run one point's subprocess and classify it (a plain function: Dask ships it to workers).

    Parameters
    ----------
    task : mapping
        ``args`` (of the worker's own Python, in the worker's environment with the threads
        pinned: :func:`point_environment`), ``dir`` (the point directory), ``scenario_dir``
        (where the run writes its manifest), ``stages`` (pipeline stages), ``config_hash``,
        ``timeout_s``. On a cluster the paths must be on a file system shared with the client.

    Returns
    -------
    dict
        ``status`` (ok | failed | timeout), ``reason``, ``returncode``, ``wall_s`` (s).
    """
    point_dir = Path(task["dir"])
    scenario_dir = Path(task["scenario_dir"])
    if scenario_dir.exists():  # never mix a rerun with an earlier run's files
        shutil.rmtree(scenario_dir)
    point_dir.mkdir(parents=True, exist_ok=True)
    (point_dir / POINT_RECORD).unlink(missing_ok=True)
    t0 = time.perf_counter()
    with open(point_dir / POINT_STDERR, "wb") as err:
        proc = _start_point(task["args"], err)
        if isinstance(proc, str):
            return {"status": "failed", "reason": proc, "returncode": None, "wall_s": 0.0}
        (point_dir / "pid").write_text(f"{proc.pid}\n")
        try:
            code = proc.wait(timeout=task["timeout_s"])
        except subprocess.TimeoutExpired:
            _kill_group(proc)
            code = None
        finally:
            with _LIVE_LOCK:
                _LIVE.discard(proc)
    wall = time.perf_counter() - t0
    (point_dir / "pid").unlink(missing_ok=True)
    stderr = (point_dir / POINT_STDERR).read_text(errors="replace")
    if code is None:
        status, reason = "timeout", f"over the per-point limit of {task['timeout_s']:g} s"
    elif code in (0, 1) and manifest_complete(scenario_dir, task["config_hash"], task["stages"]):
        status, reason = "ok", ""
    else:
        status = "failed"
        reason = _last_line(stderr) or f"exit code {code}"
        if code < 0:
            reason = f"killed by {signal.Signals(-code).name}" + (f": {reason}" if stderr else "")
    return {"status": status, "reason": reason, "returncode": code, "wall_s": round(wall, 3)}


_LIVE: set[subprocess.Popen] = set()  # the points running in this process (killed on Ctrl-C)
_LIVE_LOCK = threading.Lock()
_STOP = threading.Event()  # set: no new point starts in this process


def _start_point(args: Sequence[str], err: Any) -> subprocess.Popen | str:
    """Start ``python ARGS`` as a live point (its own process group), or say why not."""
    with _LIVE_LOCK:
        if _STOP.is_set():
            return "the sweep was interrupted"
        try:
            proc = subprocess.Popen(
                [sys.executable, *args],
                stdout=subprocess.DEVNULL,
                stderr=err,
                env=point_environment(),
                start_new_session=True,  # its own process group: a timeout kills all of it
            )
        except OSError as exc:
            return f"cannot start {sys.executable}: {exc.strerror or exc}"
        _LIVE.add(proc)
        return proc


def kill_running_points() -> None:
    """Start no further point, and SIGKILL the process group of every running one."""
    with _LIVE_LOCK:
        _STOP.set()
        running = list(_LIVE)
    for proc in running:
        _kill_group(proc)


def _kill_group(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        proc.kill()
    proc.wait()


# --------------------------------------------------------------------------- reuse
def point_record(point: Point, code: Mapping[str, Any]) -> dict[str, Any]:
    """What a point is computed from (compared before reusing it)."""
    return {
        "point": point.id,
        "scenario": point.scenario,
        "seed": point.seed,
        "overrides": list(point.overrides),
        "config_hash": config_hash(point.cfg),
        "code": dict(code),
    }


def reusable_result(point: Point, point_dir: Path, code: Mapping[str, Any]) -> dict | None:
    """The recorded result of a finished ``ok`` point computed from the same inputs, else None."""
    try:
        record = json.loads((point_dir / POINT_RECORD).read_text())
    except (OSError, json.JSONDecodeError):
        return None
    expected = point_record(point, code)
    same = all(record.get(key) == value for key, value in expected.items())
    if not same or record.get("result", {}).get("status") != "ok":
        return None
    cfg = point.cfg
    if not manifest_complete(point_dir / cfg.name, config_hash(cfg), pipeline_stages(cfg)):
        return None
    return dict(record["result"])


# --------------------------------------------------------------------------- executors
@dataclass(frozen=True)
class Executor:
    """Where the points run: ``local`` processes, a ``dask`` LocalCluster, or a ``scheduler``."""

    kind: Literal["local", "dask"] = "local"
    workers: int | None = None
    scheduler: str | None = None

    def describe(self) -> dict[str, Any]:
        kind = "dask-scheduler" if self.scheduler else self.kind
        return {"kind": kind, "workers": self.n_workers(), "scheduler": self.scheduler}

    def n_workers(self) -> int:
        return self.workers if self.workers else (os.cpu_count() or 1)


def _run_local(tasks: list[dict], workers: int, done: Callable[[int, dict], None]) -> None:
    """Each task's subprocess from a thread of a pool of ``workers`` (the work is the child's)."""
    _STOP.clear()
    pool = ThreadPoolExecutor(max_workers=workers)
    futures = {pool.submit(run_point, task): k for k, task in enumerate(tasks)}
    try:
        for future in as_completed(futures):
            done(futures[future], future.result())
    except BaseException:  # Ctrl-C or a bug: leave no point running (each has its own group)
        pool.shutdown(wait=False, cancel_futures=True)
        kill_running_points()
        raise
    pool.shutdown()


DASK_MISSING = ("--executor dask (and --scheduler) need the 'distributed' package, which is not "
                "installed: pip install 'dtrepro[dask]'")
"""The one line for a Dask sweep without the ``dask`` extra (pyproject's optional dependency)."""


def require_distributed() -> None:
    """Raise :class:`SweepError` (:data:`DASK_MISSING`) unless ``distributed`` can be imported."""
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise SweepError(DASK_MISSING) from None


def _dask_client(executor: Executor) -> Any:
    from distributed import Client, LocalCluster

    if executor.scheduler:
        if not re.match(r"^(tcp|tls|inproc|ucx)://[^\s/]+$", executor.scheduler):
            raise SweepError(f"--scheduler {executor.scheduler!r}: expected tcp://HOST:PORT")
        try:
            return Client(executor.scheduler, timeout="5s")
        except (OSError, TimeoutError, ValueError) as exc:
            first = " ".join(str(exc).split())[:200]
            raise SweepError(
                f"--scheduler {executor.scheduler}: cannot connect ({first})"
            ) from None
    cluster = LocalCluster(
        n_workers=executor.n_workers(),
        threads_per_worker=1,
        processes=True,
        dashboard_address=":0",  # any free port, never a fixed one
    )
    return Client(cluster)


def _run_dask(tasks: list[dict], executor: Executor, done: Callable[[int, dict], None]) -> None:
    """The same subprocesses as dask tasks (one point per task, never retried by dask)."""
    from distributed import as_completed as dask_completed

    client = _dask_client(executor)
    try:
        futures = {
            client.submit(run_point, task, key=f"point-{task['id']}", pure=False, retries=0): k
            for k, task in enumerate(tasks)
        }
        for future in dask_completed(futures):
            k = futures[future]
            try:
                result = future.result()
            except Exception as exc:  # a lost worker: only its point fails
                reason = f"dask task failed: {type(exc).__name__}: {_last_line(str(exc))}"
                result = {"status": "failed", "reason": reason, "returncode": None, "wall_s": 0.0}
            done(k, result)
    finally:
        cluster = getattr(client, "cluster", None)
        client.close()
        if cluster is not None and not executor.scheduler:
            cluster.close()


# --------------------------------------------------------------------------- tables
def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return str(int(value))
    if isinstance(value, float):
        return "" if math.isnan(value) else repr(value)
    if isinstance(value, int | str):
        return str(value)
    return json.dumps(value, sort_keys=True)


def point_row(
    point: Point,
    result: Mapping[str, Any],
    sweep_dir: Path,
    extra_thresholds: Sequence[SweepThreshold] = (),
) -> dict[str, str]:
    """One row of points.csv: identity, status, overrides, metrics and threshold verdicts (the
    scenario's, then the sweep file's ``extra_thresholds``)."""
    from dtrepro.check import collect_metrics, evaluate
    from dtrepro.config import Threshold

    point_dir = sweep_dir / "points" / point.id
    row = {
        "point": point.id,
        "scenario": point.cfg.name,
        "seed": str(point.seed),
        "status": result["status"],
        "reason": result.get("reason", ""),
        "wall_s": f"{float(result.get('wall_s', 0.0)):.3f}",
        "dir": point_dir.relative_to(sweep_dir).as_posix(),
    }
    row.update({f"set:{k}": v for k, v in point.assignments().items()})
    if result["status"] != "ok":
        return row
    metrics = collect_metrics(point_dir / point.cfg.name)
    for stage in sorted(metrics):
        for key in sorted(metrics[stage]):
            row[f"m:{stage}:{key}"] = _cell(metrics[stage][key])
    for check in evaluate(point.cfg.thresholds, metrics):
        row[f"pass:{check.metric}"] = "" if check.value is None else str(int(check.passed))
    for bar in extra_thresholds:
        (check,) = evaluate([Threshold(metric=bar.metric, op=bar.op, bound=bar.bound)], metrics)
        row[bar.column] = "" if check.value is None else str(int(check.passed))
    return row


def _columns(rows: Iterable[Mapping[str, str]]) -> list[str]:
    seen: dict[str, None] = {}
    for row in rows:
        seen.update(dict.fromkeys(row))
    sets = [c for c in seen if c.startswith("set:")]
    metrics = sorted(c for c in seen if c.startswith("m:"))
    passes = [c for c in seen if c.startswith("pass:")]
    return [*FIXED_COLUMNS, *sets, *metrics, *passes]


def csv_text(rows: list[Mapping[str, str]], columns: Sequence[str]) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow([row.get(c, "") for c in columns])
    return buf.getvalue()


def _number(text: str) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


def summary_rows(points: list[Point], rows: list[Mapping[str, str]]) -> list[dict[str, str]]:
    """Long-format statistics per (scenario, group, column) over the ok points."""
    import numpy as np

    columns = [c for c in _columns(rows) if c.startswith(("m:", "pass:"))]
    groups: dict[tuple[str, str], list[Mapping[str, str]]] = {}
    for point, row in zip(points, rows, strict=True):
        groups.setdefault((row["scenario"], point.group), []).append(row)
    present = {
        scenario: [c for c in columns if any(r.get(c) for r in rows if r["scenario"] == scenario)]
        for scenario in {r["scenario"] for r in rows}
    }
    out = []
    for (scenario, group), members in groups.items():
        ok = [r for r in members if r["status"] == "ok"]
        for column in present[scenario]:
            values = np.array([_number(r.get(column, "")) for r in ok], dtype=float)
            values = values[np.isfinite(values)]
            stats = {k: "" for k in ("mean", "std", "p5", "p50", "p95", "pass_rate")}
            if values.size and column.startswith("pass:"):
                stats["pass_rate"] = repr(float(values.mean()))
            elif values.size:
                p5, p50, p95 = np.percentile(values, [5, 50, 95])
                stats.update(
                    mean=repr(float(values.mean())),
                    std=repr(float(values.std(ddof=1))) if values.size > 1 else "",
                    p5=repr(float(p5)),
                    p50=repr(float(p50)),
                    p95=repr(float(p95)),
                )
            out.append(
                {
                    "scenario": scenario,
                    "group": group,
                    "n_points": str(len(members)),
                    "n_ok": str(len(ok)),
                    "column": column,
                    **stats,
                }
            )
    return out


SUMMARY_COLUMNS = (
    "scenario", "group", "n_points", "n_ok", "column", "mean", "std", "p5", "p50", "p95",
    "pass_rate",
)  # fmt: skip


# --------------------------------------------------------------------------- the sweep
@dataclass
class SweepResult:
    """What :func:`run_sweep` did: the sweep directory, the rows, and how many were reused."""

    directory: Path
    rows: list[dict[str, str]]
    reused: int
    counts: dict[str, int]


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _phases(
    points: list[Point],
    pending: list[int],
    results: Mapping[int, Mapping[str, Any]],
    sweep_dir: Path,
    share: bool,
) -> list[list[tuple[int, Path | None]]]:
    """The pending points in two phases of ``(index, reuse source)``: first one point of each
    (scenario, seed) without a finished point, then the others, each reusing the upstream stages
    (``dtrepro run --reuse-from``) of its group's first point. Without ``share``, one phase and no
    reuse. The bytes of a point do not depend on it: reused stages are copies of what the point
    would compute."""
    if not share:
        return [[(k, None) for k in pending]]
    source: dict[tuple[str, int], int] = {}
    for k, result in results.items():
        if result.get("status") == "ok":
            source.setdefault((points[k].scenario, points[k].seed), k)
    first, second = [], []
    for k in pending:
        group = (points[k].scenario, points[k].seed)
        if group in source:
            second.append((k, sweep_dir / "points" / points[source[group]].id))
        else:
            source[group] = k
            first.append((k, None))
    return [phase for phase in (first, second) if phase]


def _task(
    point: Point, sweep_dir: Path, timeout_s: float, reuse_from: Path | None = None,
    figures: bool = True,
) -> dict[str, Any]:
    point_dir = sweep_dir / "points" / point.id
    reuse = [] if reuse_from is None else ["--reuse-from", str(reuse_from)]
    reuse += [] if figures else ["--no-figures"]
    return {
        "id": point.id,
        "args": [*point_arguments(point, point_dir), *reuse],
        "dir": str(point_dir),
        "scenario_dir": str(point_dir / point.cfg.name),
        "stages": list(pipeline_stages(point.cfg)),
        "config_hash": config_hash(point.cfg),
        "timeout_s": timeout_s,
    }


def run_sweep(
    sweep_path: Path | str,
    out: Path | str,
    executor: Executor = Executor(),
    force: bool = False,
    progress: Callable[[str, int], Any] | None = None,
) -> SweepResult:
    """Expand, validate and run a sweep; write points.csv, summary.csv, sweep.json and figures.

    Parameters
    ----------
    sweep_path : path
        The sweep file (see the module docstring).
    out : path
        Output root; the sweep goes to ``out/sweeps/<name>/``.
    executor : Executor
        Local processes (default, all cores) or Dask.
    force : bool
        Rerun every point, even finished ones.
    progress : callable, optional
        ``(description, total) -> handle`` with ``advance()`` and ``close()`` (the CLI's bar).

    Raises
    ------
    SweepError
        Bad sweep file, key path or value, or an unreachable scheduler (before any point runs).
    """
    from dtrepro.context import atomic_write_bytes, json_dumps

    if executor.kind == "dask" or executor.scheduler:
        require_distributed()
    sweep = load_sweep(sweep_path)
    points = expand(sweep, Path(sweep_path))
    sweep_dir = Path(out) / "sweeps" / sweep.name
    started = _now()
    code = code_version()
    results: dict[int, dict[str, Any]] = {}
    pending: list[int] = []
    for k, point in enumerate(points):
        found = None if force else reusable_result(point, sweep_dir / "points" / point.id, code)
        if found is None:
            pending.append(k)
        else:
            results[k] = found
    handle = progress(f"sweep {sweep.name}", len(points)) if progress else None
    if handle is not None and results:
        handle.advance(len(results))

    def done(k: int, result: dict[str, Any]) -> None:
        results[k] = result
        record = {**point_record(points[k], code), "result": result}
        atomic_write_bytes(sweep_dir / "points" / points[k].id / POINT_RECORD,
                           json_dumps(record).encode())  # fmt: skip
        if handle is not None:
            handle.advance(1)

    try:
        for phase in _phases(points, pending, results, sweep_dir, sweep.share_upstream):
            tasks = [_task(points[k], sweep_dir, sweep.timeout_s, source, sweep.figures)
                     for k, source in phase]
            keys = [k for k, _ in phase]

            def done_in_phase(index: int, result: dict[str, Any], keys=keys) -> None:
                done(keys[index], result)

            if tasks and (executor.kind == "dask" or executor.scheduler):
                _run_dask(tasks, executor, done_in_phase)
            elif tasks:
                _run_local(tasks, executor.n_workers(), done_in_phase)
    finally:
        if handle is not None:
            handle.close()
    rows = [point_row(p, results[k], sweep_dir, sweep.bars) for k, p in enumerate(points)]
    atomic_write_bytes(sweep_dir / "points.csv", csv_text(rows, _columns(rows)).encode())
    summary = summary_rows(points, rows)
    atomic_write_bytes(sweep_dir / "summary.csv", csv_text(summary, SUMMARY_COLUMNS).encode())
    counts = {s: sum(r["status"] == s for r in rows) for s in ("ok", "failed", "timeout")}
    info = {
        "sweep": sweep.model_dump(mode="json"),
        "source": str(sweep_path),
        "executor": executor.describe(),
        "code": code,
        "seeds_resolved": sorted({p.seed for p in points}),
        "n_points": len(points),
        "reused": len(points) - len(pending),
        "counts": counts,
        "started_utc": started,
        "finished_utc": _now(),
    }
    atomic_write_bytes(sweep_dir / "sweep.json", json_dumps(info).encode())
    from dtrepro.figures.sweep_fig import draw_sweep_figures

    draw_sweep_figures(sweep_dir)
    return SweepResult(sweep_dir, rows, len(points) - len(pending), counts)
