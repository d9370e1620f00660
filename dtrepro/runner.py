"""Stage runner: output directories, atomic writes, per-stage RNG streams, provenance, the run
manifest and the figure schedule.

A stage is a function ``(cfg, ctx) -> None`` that reads its inputs through ``ctx`` and writes its
artifacts through ``ctx.writer`` (:class:`dtrepro.context.StageContext`,
:class:`dtrepro.context.ArtifactWriter`, re-exported here); it holds the science, the runner
holds the I/O bookkeeping.
Before a stage runs, the artifacts it needs (:data:`dtrepro.stages.SPECS`) are verified: recorded
in the manifest by a stage computed from the same config sections and seed, and unchanged since
(:func:`check_inputs`). ``<out>/<scenario>/manifest.json`` holds the latest resolved config, its
hash and seed, package versions, the git commit (with a dirty flag), the ``DTREPRO_*``
environment knobs and, per stage, its wall time, the hash of the config part it read
(:func:`stage_hash`), the SHA-256 of its inputs and of every artifact and figure it wrote; it is
rewritten atomically per stage (the stage's entry is dropped before the stage writes).
Figures are drawn by :class:`FigureScheduler` from the artifacts, as soon as they are written.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import subprocess
import time
from collections.abc import Callable, Mapping
from datetime import datetime, timezone
from functools import lru_cache
from importlib import metadata
from pathlib import Path
from typing import Any

from dtrepro.config import Scenario, canonical_json, config_hash
from dtrepro.context import (  # noqa: F401  (re-exported: the runner's public names)
    ArtifactWriter,
    StageContext,
    atomic_write_bytes,
    json_dumps,
    sha256_file,
    stage_rng,
)
from dtrepro.figures import (
    FIGURE_JOBS,
    figure_workers,
    remove_stale_figures,
    render_job,
    select_jobs,
    warm_up,
)

PACKAGES = ("numpy", "scipy", "casadi", "networkx", "matplotlib", "pandas", "pydantic", "numba")
REPO_ROOT = Path(__file__).resolve().parent.parent


class ProvenanceError(ValueError):
    """A stage's inputs (or a checked result) were produced from another config or seed, or
    changed after the stage that wrote them recorded them. The message is one line naming the
    stage and what differs."""


def git_state() -> dict[str, Any]:
    def run(*args: str) -> str | None:
        try:
            return subprocess.run(
                ["git", *args], cwd=REPO_ROOT, capture_output=True, text=True, timeout=5, check=True
            ).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return None

    commit = run("rev-parse", "HEAD")
    status = run("status", "--porcelain", "--untracked-files=no")
    return {"commit": commit, "dirty": bool(status) if status is not None else None}


@lru_cache(maxsize=1)
def code_version() -> dict[str, Any]:
    """What the points are computed by: package version, git commit, a hash of uncommitted edits.

    The diff hash makes a dirty tree's points reusable only by the same uncommitted code.
    """
    from dtrepro import __version__

    state = git_state()
    version: dict[str, Any] = {"dtrepro": __version__, **state}
    if state.get("dirty"):
        try:
            diff = subprocess.run(
                ["git", "diff", "HEAD", "--binary"],
                cwd=REPO_ROOT,
                capture_output=True,
                timeout=10,
                check=True,
            ).stdout
            version["diff_sha256"] = hashlib.sha256(diff).hexdigest()
        except (OSError, subprocess.SubprocessError):
            version["diff_sha256"] = None
    return version


def package_versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in ("dtrepro", *PACKAGES):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def environment_knobs() -> dict[str, str]:
    """The ``DTREPRO_*`` environment variables (compile backend, figure workers, ...) and those
    of :data:`dtrepro.NUMERIC_ENVIRONMENT` (BLAS threads, the numpy and OpenBLAS kernels)."""
    from dtrepro import NUMERIC_ENVIRONMENT

    return {k: v for k, v in sorted(os.environ.items())
            if k.startswith("DTREPRO_") or k in NUMERIC_ENVIRONMENT}


def scenario_dir(out: Path, cfg: Scenario) -> Path:
    return Path(out) / cfg.name


# --------------------------------------------------------------------------- provenance


def _spec(stage: str):
    from dtrepro.stages import SPECS

    return SPECS[stage]


def stage_view(config: Mapping[str, Any], stage: str) -> dict[str, Any]:
    """The part of a resolved config (``canonical_json`` as a dict) that ``stage`` reads: its
    sections, and the seed if it draws random numbers."""
    spec = _spec(stage)
    view = {name: config.get(name) for name in spec.sections}
    if spec.seeded:
        view["seed"] = config.get("seed")
    return view


def stage_hash(config: Mapping[str, Any], stage: str) -> str:
    """SHA-256 of :func:`stage_view` (canonical JSON): what a stage's outputs were computed from."""
    text = json.dumps(stage_view(config, stage), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def _flatten(value: Any, prefix: str, out: dict[str, Any]) -> dict[str, Any]:
    if isinstance(value, dict):
        for key, item in value.items():
            _flatten(item, f"{prefix}.{key}" if prefix else key, out)
    else:
        out[prefix] = value
    return out


def config_differences(recorded: Mapping[str, Any], current: Mapping[str, Any], stage: str,
                       limit: int = 3) -> str:
    """``"sim.horizon_s 60 here 150"``-style summary of how the config ``stage`` was computed from
    differs from ``current`` (dotted fields, at most ``limit``)."""
    old = _flatten(stage_view(recorded, stage), "", {})
    new = _flatten(stage_view(current, stage), "", {})
    keys = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
    parts = [f"{k}={json.dumps(old.get(k))} there, {json.dumps(new.get(k))} here"
             for k in keys[:limit]]
    more = f" and {len(keys) - limit} more" if len(keys) > limit else ""
    return "; ".join(parts) + more if parts else "another config"


def _current_config(cfg: Scenario) -> dict[str, Any]:
    return json.loads(canonical_json(cfg))


def stage_problem(manifest: Mapping[str, Any], stage: str, current: Mapping[str, Any],
                  scenario_dir: Path) -> str | None:
    """Why the recorded outputs of ``stage`` do not belong to ``current`` (None if they do):
    not recorded, computed from another config or seed, an artifact changed on disk since, or an
    input that has changed since the stage read it."""
    entry = manifest.get("stages", {}).get(stage)
    if entry is None:
        return "not recorded in the manifest (never run, interrupted, or written by another run)"
    if entry.get("stage_hash") != stage_hash(current, stage):
        recorded = manifest.get("configs", {}).get(entry.get("config_hash"), {})
        why = config_differences(recorded, current, stage)
        return f"computed from another config or seed ({why})"
    for rel, digest in entry.get("artifacts", {}).items():
        path = scenario_dir / rel
        if not path.is_file() or sha256_file(path) != digest:
            return f"{rel} changed on disk since the stage wrote it (another run?)"
    for rel, digest in entry.get("inputs", {}).items():
        upstream = manifest.get("stages", {}).get(rel.split("/", 1)[0], {})
        if upstream.get("artifacts", {}).get(rel) != digest:
            return f"computed from a {rel} that has changed since"
    return None


def check_inputs(stage: str, cfg: Scenario, sdir: Path) -> dict[str, str]:
    """Verify the artifacts ``stage`` needs: present (else FileNotFoundError, "run the 'X' stage
    first"), recorded in the manifest by a stage computed from this config and seed, and unchanged
    since (else :class:`ProvenanceError`). Returns their SHA-256 by path."""
    needs = _spec(stage).needs_for(cfg)
    if not needs:
        return {}
    manifest = read_manifest(sdir)
    current = _current_config(cfg)
    hashes: dict[str, str] = {}
    for need in needs:
        path = sdir / need.path
        if not path.is_file():
            raise FileNotFoundError(
                f"{path} is missing: run the '{need.stage}' stage first "
                f"(e.g. `dtrepro run {cfg.name}`)"
            )
        entry = manifest.get("stages", {}).get(need.stage)
        digest = sha256_file(path)
        if entry is None:
            why = "is not recorded in the manifest (interrupted or foreign run)"
        elif entry.get("stage_hash") != stage_hash(current, need.stage):
            recorded = manifest.get("configs", {}).get(entry.get("config_hash"), {})
            why = ("was computed from another config or seed ("
                   f"{config_differences(recorded, current, need.stage)})")
        elif entry.get("artifacts", {}).get(need.path) != digest:
            why = "changed on disk since its stage recorded it (another run?)"
        else:
            hashes[need.path] = digest
            continue
        raise ProvenanceError(
            f"{stage}: its input {need.path} {why}; rerun the '{need.stage}' stage with this "
            "config and seed"
        )
    return hashes


def verify_results(cfg: Scenario, sdir: Path) -> dict[str, str]:
    """Every stage with results under ``sdir`` whose outputs do not belong to one consistent run
    of ``cfg`` (manifest, config and seed, artifact hashes), with the reason."""
    from dtrepro.stages import SPECS

    manifest = read_manifest(sdir)
    current = _current_config(cfg)
    problems = {}
    for stage in SPECS:
        if (sdir / stage).is_dir() or stage in manifest.get("stages", {}):
            problem = stage_problem(manifest, stage, current, sdir)
            if problem is not None:
                problems[stage] = problem
    return problems


# --------------------------------------------------------------------------- manifest


def read_manifest(sdir: Path) -> dict[str, Any]:
    path = Path(sdir) / "manifest.json"
    if not path.is_file():
        return {}
    try:
        manifest = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        return {}
    return manifest if isinstance(manifest, dict) else {}


class _ManifestLock:
    """An exclusive lock on the scenario directory (no lock file is left behind) while the
    manifest is read, changed and replaced, so concurrent runs never lose each other's entries."""

    def __init__(self, sdir: Path) -> None:
        self.sdir = Path(sdir)
        self.fd: int | None = None

    def __enter__(self) -> _ManifestLock:
        self.sdir.mkdir(parents=True, exist_ok=True)
        try:
            import fcntl

            self.fd = os.open(self.sdir, os.O_RDONLY)
            fcntl.flock(self.fd, fcntl.LOCK_EX)
        except (ImportError, OSError):  # pragma: no cover - no flock: best effort
            self.fd = None
        return self

    def __exit__(self, *exc: Any) -> None:
        if self.fd is not None:
            os.close(self.fd)  # releases the lock


def _edit_manifest(
    sdir: Path, cfg: Scenario | None, edit: Callable[[dict[str, Any]], None]
) -> Path:
    """Apply ``edit`` to the stage entries and write the manifest atomically: top level the
    latest config a stage ran with (resolved, hash, seed; ``cfg``, or unchanged if None), package
    versions, git state, environment knobs; per stage what it was computed from; ``configs`` the
    resolved configs the entries refer to."""
    path = Path(sdir) / "manifest.json"
    with _ManifestLock(sdir):
        old = read_manifest(sdir)
        stages = dict(old.get("stages", {}))
        configs = dict(old.get("configs", {}))
        if cfg is not None:
            top = {"scenario": cfg.name, "config_hash": config_hash(cfg), "seed": cfg.seed}
            configs[top["config_hash"]] = _current_config(cfg)
        else:
            top = {key: old.get(key) for key in ("scenario", "config_hash", "seed")}
        edit(stages)
        used = {entry.get("config_hash") for entry in stages.values()} | {top["config_hash"]}
        manifest = {
            **top,
            "config": configs.get(top["config_hash"]),
            "configs": {k: v for k, v in sorted(configs.items()) if k in used},
            "versions": package_versions(),
            "git": git_state(),
            "code": code_version(),
            "environment": environment_knobs(),
            "stages": dict(sorted(stages.items())),
        }
        atomic_write_bytes(path, json_dumps(manifest).encode())
    return path


def update_manifest(sdir: Path, cfg: Scenario, stage: str, entry: dict[str, Any]) -> Path:
    """Record ``entry`` as stage ``stage``'s (replacing any earlier one)."""
    return _edit_manifest(sdir, cfg, lambda stages: stages.__setitem__(stage, entry))


def forget_stage(sdir: Path, cfg: Scenario, stage: str) -> Path:
    """Drop ``stage``'s entry before it overwrites its files: a kill then leaves a manifest that
    claims nothing the files on disk do not hold."""
    return _edit_manifest(sdir, cfg, lambda stages: stages.pop(stage, None))


def record_figures(sdir: Path, drawn: Mapping[str, Mapping[str, str]]) -> None:
    """Add the figure files drawn for each stage (with their SHA-256) to its manifest entry."""
    if not drawn:
        return

    def edit(stages: dict[str, Any]) -> None:
        for stage, files in drawn.items():
            if stage in stages:
                stages[stage] = {**stages[stage], "figures": dict(sorted(files.items()))}

    _edit_manifest(sdir, cfg=None, edit=edit)


# --------------------------------------------------------------------------- figures


def _can_fork() -> bool:
    import multiprocessing
    import threading

    return "fork" in multiprocessing.get_all_start_methods() and threading.active_count() == 1


def _start_pool(workers: int):
    """A process pool of ``workers`` and whether it forks (only when this process runs no other
    thread; spawned workers re-import everything)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    forked = _can_fork()
    context = multiprocessing.get_context("fork" if forked else "spawn")
    return ProcessPoolExecutor(workers, mp_context=context), forked


def _offloaded(fn: Callable[..., Any], args: tuple, warm: tuple[str, ...] | None) -> Any:
    """Worker side of :meth:`FigureScheduler.submit`: ``fn(*args)``, then (if figures follow)
    import the plotting stack, which the worker would otherwise do in its first figure job."""
    result = fn(*args)
    if warm is not None:
        warm_up(warm)
    return result


def _draw(job: Any, cfg: Scenario, sdir: Path) -> dict[str, str]:
    return render_job(job, cfg, sdir)


class FigureScheduler:
    """Draws the figures of a run while its stages go on, in worker processes.

    Parameters
    ----------
    cfg : Scenario
        The resolved config the artifacts are computed from (the manifest's).
    sdir : Path
        ``<out>/<scenario>/``.
    jobs : list of dtrepro.figures.FigureJob
        The figures to draw (:func:`dtrepro.figures.select_jobs`).
    planned : iterable of str
        Artifact units this run writes (``"flow"``, ``"sim/dt"``, ...): a job starts when those
        of them it reads are :meth:`done`; the others it reads are taken from disk, at
        :meth:`finish` if it reads no planned unit.
    workers : int, optional
        Worker processes (default ``$DTREPRO_FIGURE_WORKERS`` or min(2, cores)); with 1 every
        figure is drawn in this process, in order, when it becomes ready. Workers are forked when
        this process runs no other thread (spawned otherwise) and import the plotting stack while
        the stages compute; stages may also run work in them (:meth:`submit`).
    """

    def __init__(self, cfg: Scenario, sdir: Path, jobs: list, planned=(), workers=None) -> None:
        self.cfg, self.sdir = cfg, Path(sdir)
        self._jobs = list(jobs)
        self._pending = list(jobs)
        self._order = {id(job): FIGURE_JOBS.index(job) for job in jobs}
        self._planned = set(planned)
        self._done: set[str] = set()
        self._results: list[tuple[Any, Any]] = []
        self._pool = None
        workers = figure_workers() if workers is None else workers
        self._modules = tuple(sorted({job.module for job in jobs}))
        self._three_d = any(job.stage == "sim" for job in jobs)
        if workers > 1:
            self._pool, forked = _start_pool(workers)
            # forked: one worker imports the plotting stack at once, the other when it draws its
            # first figure (it may first run a stage's work); spawned workers both start empty
            for _ in range((1 if forked else workers) if jobs else 0):
                self._pool.submit(warm_up, self._modules, self._three_d)

    @property
    def parallel(self) -> bool:
        return self._pool is not None

    def submit(self, fn: Callable[..., Any], *args: Any):
        """Run ``fn(*args)`` in a worker (a :class:`concurrent.futures.Future`); only with
        workers."""
        if self._pool is None:
            raise RuntimeError("no worker processes (workers=1)")
        warm = self._modules if self._pending else None
        return self._pool.submit(_offloaded, fn, args, warm)

    def _ready(self, job: Any, final: bool) -> bool:
        planned = [unit for unit in job.units if unit in self._planned]
        if final:
            return True
        return bool(planned) and all(unit in self._done for unit in planned)

    def _submit_ready(self, final: bool) -> None:
        for job in [j for j in self._pending if self._ready(j, final)]:
            self._pending.remove(job)
            if self._pool is None:
                self._results.append((job, _draw(job, self.cfg, self.sdir)))
            else:
                self._results.append((job, self._pool.submit(_draw, job, self.cfg, self.sdir)))

    def done(self, unit: str) -> None:
        """Unit ``unit`` (a stage, or ``sim/<variant>``) is on disk: start what waited for it."""
        self._done.add(unit)
        self._submit_ready(final=False)

    def finish(self, stages=None) -> dict[str, dict[str, str]]:
        """Start the remaining jobs, wait for all; returns the files drawn per stage.

        Figure files under the folders of ``stages`` (default: those of the jobs) that this run
        did not draw (another figure set, or a run without figures) are removed: they would show
        older artifacts than the ones on disk.
        """
        self._submit_ready(final=True)
        drawn: dict[str, dict[str, str]] = {}
        for job, result in sorted(self._results, key=lambda item: self._order[id(item[0])]):
            files = result if isinstance(result, dict) else result.result()
            drawn.setdefault(job.stage, {}).update(files)
        self._results = []
        self.close()
        scope = {job.stage for job in self._jobs} if stages is None else set(stages)
        every = {path: digest for files in drawn.values() for path, digest in files.items()}
        for stage in sorted(scope):
            if (self.sdir / stage).is_dir():
                remove_stale_figures(self.sdir / stage, self.sdir, every)
        return drawn

    def close(self) -> None:
        """Stop the workers (cancelling what has not started if the run failed)."""
        if self._pool is not None:
            self._pool.shutdown(wait=not self._pending and not self._results,
                                cancel_futures=True)
            self._pool = None

    def __enter__(self) -> FigureScheduler:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        self.close()


# --------------------------------------------------------------------------- stages


def run_stage(
    stage: str,
    fn: Callable[[Scenario, StageContext], Any],
    cfg: Scenario,
    out: Path,
    progress: Callable[[str, int], Any] | None = None,
    scheduler: FigureScheduler | None = None,
    figure_set: str = "paper",
) -> dict[str, Any]:
    """Run one stage into ``<out>/<scenario>/<stage>/`` and record it in the manifest.

    Its inputs are verified first (:func:`check_inputs`); its manifest entry is dropped before it
    writes and written (atomically) once it has, with the hash of the config it read
    (:func:`stage_hash`), the seed, the SHA-256 of its inputs and of its artifacts. Without a
    ``scheduler`` (one stage alone) its figures of ``figure_set`` are drawn here.
    """
    sdir = scenario_dir(out, cfg)
    spec = _spec(stage)
    inputs = check_inputs(stage, cfg, sdir)
    own = scheduler is None
    if own:
        units = [f"sim/{v}" for v in _sim_variants()] if stage == "sim" else [stage]
        scheduler = FigureScheduler(cfg, sdir, select_jobs([stage], figure_set), units)
    try:
        info = _run_recorded(stage, spec, fn, cfg, sdir, inputs, progress, scheduler)
        scheduler.done(stage)
        if own:
            record_figures(sdir, scheduler.finish([stage]))
    finally:
        if own:
            scheduler.close()
    return info


def _sim_variants() -> tuple[str, ...]:
    from dtrepro.stages import SIM_VARIANTS

    return SIM_VARIANTS


def _run_recorded(stage, spec, fn, cfg, sdir, inputs, progress, scheduler) -> dict[str, Any]:
    from dtrepro.readings import reading_values

    readings = reading_values(cfg.model_dump(), tuple(spec.sections))
    writer = ArtifactWriter(sdir / stage, base=sdir, readings=readings)
    namespace = spec.rng_namespace or stage
    ctx = StageContext(cfg, sdir, stage, writer, stage_rng(cfg.seed, namespace), progress,
                       scheduler, namespace)
    forget_stage(sdir, cfg, stage)
    t0 = time.perf_counter()
    result = fn(cfg, ctx)
    seconds = time.perf_counter() - t0
    current = _current_config(cfg)
    entry = {
        "seconds": round(seconds, 4),
        "config_hash": config_hash(cfg),
        "stage_hash": stage_hash(current, stage),
        "sections": list(spec.sections),
        "seed": cfg.seed if spec.seeded else None,
        "inputs": dict(sorted(inputs.items())),
        "finished_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "artifacts": dict(sorted(writer.written.items())),
    }
    update_manifest(sdir, cfg, stage, entry)
    return {"seconds": seconds, "artifacts": writer.written, "result": result}


def reusable_stages(cfg: Scenario, source_sdir: Path, stages: tuple[str, ...]) -> list[str]:
    """Of ``stages`` (in pipeline order), those whose recorded outputs in ``source_sdir`` belong
    to ``cfg`` (:func:`stage_problem` finds nothing: the same view of the config and seed, the
    artifacts unchanged, inputs from stages reused too) and were computed by the same code
    (:func:`code_version`); none when ``source_sdir`` holds no manifest."""
    source = read_manifest(source_sdir)
    if not source or source.get("code") != code_version():
        return []
    current = _current_config(cfg)
    reused: list[str] = []
    for stage in stages:
        needs = {need.stage for need in _spec(stage).needs_for(cfg)}
        if needs <= set(reused) and stage_problem(source, stage, current, source_sdir) is None:
            reused.append(stage)
    return reused


def reuse_stage(stage: str, cfg: Scenario, sdir: Path, source_sdir: Path) -> dict[str, Any]:
    """Copy ``stage``'s outputs from ``source_sdir`` (checked by :func:`reusable_stages`) into
    ``sdir`` and record them, under ``cfg``'s config hash, with ``reused_from``."""
    import shutil

    entry = read_manifest(source_sdir)["stages"][stage]
    forget_stage(sdir, cfg, stage)
    target = Path(sdir) / stage
    if target.exists():
        shutil.rmtree(target)
    shutil.copytree(Path(source_sdir) / stage, target)
    entry = {**entry, "config_hash": config_hash(cfg), "reused_from": str(Path(source_sdir))}
    update_manifest(sdir, cfg, stage, entry)
    return {"seconds": 0.0, "artifacts": dict(entry.get("artifacts", {})), "result": None,
            "reused_from": str(source_sdir)}


def run_stages(
    cfg: Scenario,
    out: Path,
    stages: tuple[str, ...],
    functions: Mapping[str, Callable[..., Any]] | None = None,
    progress: Callable[[str, int], Any] | None = None,
    figure_set: str = "paper",
    variants: tuple[str, ...] | None = None,
    on_stage: Callable[[str, dict[str, Any]], Any] | None = None,
    reuse_from: Path | None = None,
) -> dict[str, dict[str, Any]]:
    """Run ``stages`` in order with one figure scheduler: each figure is drawn as soon as what it
    reads is written (the closed-loop ones while later variants simulate).

    ``functions`` overrides a stage's function (e.g. ``sim`` with chosen variants, which
    ``variants`` then names); ``on_stage(stage, info)`` is called as each stage finishes.
    ``reuse_from`` (another run's ``--out``): the leading stages whose outputs there belong to
    ``cfg`` and this code (:func:`reusable_stages`) are copied, not run (a sweep's points that
    differ only downstream share their flow estimate and topology this way).
    """
    from dtrepro.stages import STAGES

    functions = {name: (functions or {}).get(name) or STAGES[name] for name in stages}
    # imported before the workers fork, so they inherit the modules the stages load
    sdir = scenario_dir(out, cfg)
    results = {}
    if reuse_from is not None:
        source = scenario_dir(Path(reuse_from), cfg)
        for stage in reusable_stages(cfg, source, stages):
            results[stage] = reuse_stage(stage, cfg, sdir, source)
            if on_stage is not None:
                on_stage(stage, results[stage])
        stages = tuple(s for s in stages if s not in results)
    units = [s for s in stages if s != "sim"]
    if "sim" in stages:
        units += [f"sim/{v}" for v in (variants or _sim_variants())]
    with FigureScheduler(cfg, sdir, select_jobs(stages, figure_set), units) as scheduler:
        for stage in stages:
            results[stage] = run_stage(stage, functions[stage], cfg, out, progress, scheduler)
            if on_stage is not None:
                on_stage(stage, results[stage])
        record_figures(sdir, scheduler.finish(stages))
    return results


def redraw_figures(sdir: Path, figure_set: str = "paper", workers: int | None = None) -> list[str]:
    """Re-draw every figure of a scenario from the artifacts on disk, each with the config its
    stage was computed from (the manifest's, never a live ``--set``); returns the files written.
    Stages not recorded in the manifest are skipped."""
    sdir = Path(sdir)
    if not sdir.is_dir():
        raise FileNotFoundError(f"{sdir} does not exist: run `dtrepro run {sdir.name}` first")
    manifest = read_manifest(sdir)
    by_config: dict[str, list[str]] = {}
    for stage, entry in manifest.get("stages", {}).items():
        if (sdir / stage).is_dir() and entry.get("config_hash") in manifest.get("configs", {}):
            by_config.setdefault(entry["config_hash"], []).append(stage)
    written: list[str] = []
    for digest, stages in sorted(by_config.items()):
        cfg = Scenario.model_validate(manifest["configs"][digest])
        with FigureScheduler(cfg, sdir, select_jobs(stages, figure_set), (), workers) as figures:
            drawn = figures.finish(stages)
        record_figures(sdir, drawn)
        written += [path for files in drawn.values() for path in files]
    return written
