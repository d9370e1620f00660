"""Command-line interface (typer), thin over the library and the stage runner.

Every scenario command takes ``SCENARIO`` (``pool``, ``lake``, ``sea`` or a YAML path), ``--out``
(default ``results/``), ``--seed`` and repeated ``--set key.path=value`` overrides. Results go to
``OUT/<scenario>/<stage>/`` and ``OUT/<scenario>/manifest.json``. Bad input exits with code 2 and a
one-line message (never wrapped, the dotted field named) before anything is computed or written:
an invalid config or override, a run over the size limits of :mod:`dtrepro.sizing` (``--force``
starts it anyway), an unusable ``--out``; the same holds for the user's errors raised inside a
stage (an infeasible eq 8 cap, too little IRL data). A result of the method that ends a stage (a
learned policy that is not admissible, a flow estimate that cannot be fitted to its log) is one
line and exit 1. Any other exception is a bug and keeps its traceback (exit 1). A failed
``check`` exits with 1.
"""

from __future__ import annotations

import functools
import json
import os
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table
from rich.text import Text

from dtrepro.config import ConfigError, Scenario, TopologyConfig, canonical_json, load_scenario

app = typer.Typer(
    add_completion=False,
    rich_markup_mode="markdown",
    no_args_is_help=True,
    help=(
        "Reproduce 'Digital Twin-Driven Swarm of AUVs for Marine Exploration' (Yan et al.) in "
        "simulation. Stages: estimate-flow (eq 2-7), plan-topology (eq 8), simulate (eq 9-20), "
        "energy (E_total); `run` does them all, `check` compares metrics with the thresholds."
    ),
)
console = Console(stderr=True)
out_console = Console()


def package_version() -> str:
    """The installed distribution's version, as the manifest records it (``versions.dtrepro``)."""
    from importlib import metadata

    try:
        return metadata.version("dtrepro")
    except metadata.PackageNotFoundError:  # run from a source tree that is not installed
        from dtrepro import __version__

        return __version__


def _print_version(value: bool) -> None:
    if value:
        out_console.print(f"dtrepro {package_version()}", highlight=False)
        raise typer.Exit(0)


@app.callback()
def _main(
    version: Annotated[
        bool,
        typer.Option("--version", is_eager=True, callback=_print_version,
                     help="print the version (the one the manifest records) and exit"),
    ] = False,
) -> None:
    """Reproduce 'Digital Twin-Driven Swarm of AUVs for Marine Exploration' (Yan et al.) in
    simulation."""

ScenarioArg = Annotated[
    str,
    typer.Argument(help="pool | lake | sea, or a path to a scenario YAML file", show_default=False),
]
OutOpt = Annotated[Path, typer.Option("--out", help="output directory")]
SeedOpt = Annotated[int | None, typer.Option("--seed", help="root seed (default: the config's)")]
SetOpt = Annotated[
    list[str] | None,
    typer.Option("--set", help="override a config value, e.g. --set sim.horizon_s=60 (repeatable)"),
]
ForceOpt = Annotated[
    bool,
    typer.Option(
        "--force",
        help="start even when the run's estimated size (memory, grid points, steps) is over a "
        "limit (dtrepro.sizing)",
    ),
]


def fail(message: str, code: int = 2) -> None:
    """Print ``error: message`` as exactly one line on stderr (never wrapped) and exit ``code``."""
    line = " ".join(str(message).split())
    console.print(Text.assemble(("error:", "bold red"), " ", line), soft_wrap=True, highlight=False)
    raise typer.Exit(code)


def load(
    scenario: str,
    seed: int | None,
    overrides: list[str] | None,
    out: Path | None = None,
    force: bool = False,
) -> Scenario:
    """Load and validate the scenario, size the run, and check ``--out`` before any computing.

    Every refusal is one line and exit 2: a bad config or override (:class:`ConfigError`), a run
    over the size limits of :mod:`dtrepro.sizing` (unless ``force``), or an ``out`` (when given)
    in which ``OUT/<name>/`` cannot be created or written.
    """
    from dtrepro.sizing import check_run_size

    try:
        cfg = load_scenario(scenario, overrides or (), seed)
        check_run_size(cfg, force)
        if out is not None:
            prepare_out(Path(out), cfg.name)
    except ConfigError as exc:
        fail(str(exc))
        raise  # unreachable
    return cfg


def prepare_out(out: Path, name: str) -> Path:
    """Create ``out/name`` and prove it writable; :class:`ConfigError` naming ``--out`` if not."""
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: is a file, not a directory")
    target = out / name
    try:
        target.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=target, prefix=".write-probe.")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ConfigError(f"--out {out}: cannot write {target} ({exc.strerror or exc})") from None
    return target


def _user_input_errors() -> tuple[type[BaseException], ...]:
    """Exception classes that mean bad user input (exit 2), among the modules loaded so far."""
    classes: list[type[BaseException]] = [ConfigError]
    for module, name in (
        ("dtrepro.topology", "InfeasibleTopologyError"),
        ("dtrepro.irl", "IRLDataError"),
    ):
        if module in sys.modules:
            classes.append(getattr(sys.modules[module], name))
    return tuple(classes)


def _method_results() -> dict[type[BaseException], str]:
    """The results of the method under a config that end a command (not bugs), each with the
    format of its one line: a learned policy that fails its admissibility test, a flow estimate
    that cannot be fitted to its log (imported only when an exception is being matched)."""
    from dtrepro.control import PolicyNotAdmissibleError
    from dtrepro.estimation import EstimationError

    return {
        PolicyNotAdmissibleError:
            "{} (the easier reading: --set control.policy.kind=acceleration)",
        EstimationError:
            "flow estimation failed: {} (a result on this log, see docs/benchmarks.md)",
    }


def user_input_boundary(command: Callable[..., Any]) -> Callable[..., Any]:
    """Wrap a command: user-input errors become one line and exit 2; a learned policy that fails
    its admissibility test or a flow estimate that cannot be fitted to its log (results of the
    method under this config, not bugs) one line and exit 1; a bug keeps its traceback."""

    @functools.wraps(command)
    def guarded(*args: Any, **kwargs: Any) -> Any:
        try:
            return command(*args, **kwargs)
        except _user_input_errors() as exc:
            lines = str(exc).strip().splitlines() or [type(exc).__name__]
            fail(lines[0])
        except tuple(_method_results()) as exc:
            results = _method_results()
            line = next(results[kind] for kind in type(exc).__mro__ if kind in results)
            fail(line.format(exc), code=1)

    return guarded


def progress_factory() -> Callable[[str, int], Any]:
    """A function ``(description, total) -> rich Progress task advancer`` for long stages."""
    from rich.progress import BarColumn, Progress, TimeElapsedColumn, TimeRemainingColumn

    def start(description: str, total: int) -> Any:
        prog = Progress(
            "[progress.description]{task.description}",
            BarColumn(),
            "[progress.percentage]{task.percentage:>3.0f}%",
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=console,
            transient=True,
            disable=not sys.stderr.isatty(),
        )
        return _ProgressHandle(prog, description, total)

    return start


class _ProgressHandle:
    def __init__(self, prog: Any, description: str, total: int) -> None:
        self.prog = prog
        self.prog.start()
        self.task = prog.add_task(description, total=total)

    def advance(self, n: int = 1) -> None:
        self.prog.advance(self.task, n)

    def close(self) -> None:
        self.prog.stop()


def _run(stages: tuple[str, ...], cfg: Scenario, out: Path, **options: Any) -> dict[str, Any]:
    """Run ``stages`` through the runner (figures scheduled alongside), one line per stage."""
    from dtrepro import runner
    from dtrepro.irl import IRLDataError

    def report(stage: str, info: dict[str, Any]) -> None:
        how = (f"reused from {info['reused_from']}" if "reused_from" in info
               else f"in {info['seconds']:.2f} s")
        console.print(
            f"[green]{cfg.name}/{stage}[/]: {len(info['artifacts'])} artifacts {how} → "
            f"{Path(out) / cfg.name / stage}",
            highlight=False,
        )

    try:
        return runner.run_stages(
            cfg, out, stages, progress=progress_factory(), on_stage=report, **options
        )
    except (FileNotFoundError, runner.ProvenanceError) as exc:
        fail(str(exc))
        raise
    except IRLDataError as exc:
        fail(f"control: {str(exc).splitlines()[0]} "
             "(more control.policy.rollouts or control.irl.rollout_s?)")
        raise


def _stale_upstream(cfg: Scenario, out: Path, stages: tuple[str, ...]) -> tuple[str, ...]:
    """Of ``stages``, those whose results in ``out`` are missing or do not belong to ``cfg``."""
    from dtrepro import runner

    sdir = runner.scenario_dir(out, cfg)
    manifest = runner.read_manifest(sdir)
    current = json.loads(canonical_json(cfg))
    return tuple(s for s in stages if runner.stage_problem(manifest, s, current, sdir))


@app.command("estimate-flow")
def estimate_flow(
    scenario: ScenarioArg,
    out: OutOpt = Path("results"),
    seed: SeedOpt = None,
    set_: SetOpt = None,
    force: ForceOpt = False,
) -> None:
    """Estimate the 3-D flow field (eq 2-7) from the AUVs' motion; write flow/ and figures.

    With `flow.survey.source: swarm` the planned topology and the swarm's own survey windows
    (stages topology and survey) are computed first unless up to date in OUT.
    """
    cfg = load(scenario, seed, set_, out, force)
    upstream = ("topology", "survey") if cfg.flow.survey.source == "swarm" else ()
    _run((*_stale_upstream(cfg, out, upstream), "flow"), cfg, out)


# the --weights path's defaults are the config's topology section's (one source of every default)
_TOPOLOGY_DEFAULTS = {name: f.default for name, f in TopologyConfig.model_fields.items()}


@app.command("plan-topology")
def plan_topology_cmd(
    scenario: Annotated[
        str | None,
        typer.Argument(
            help="pool | lake | sea or a YAML path (omit with --weights)", show_default=False
        ),
    ] = None,
    weights: Annotated[
        Path | None,
        typer.Option("--weights", help="CSV of an N×N symmetric weight matrix (no header)"),
    ] = None,
    cap: Annotated[
        int, typer.Option("--cap", help="degree cap d (with --weights)")
    ] = _TOPOLOGY_DEFAULTS["cap"],
    maximal: Annotated[
        bool, typer.Option("--maximal/--no-maximal", help="eq (8)'s maximality constraint")
    ] = _TOPOLOGY_DEFAULTS["maximal"],
    time_limit: Annotated[
        float, typer.Option("--time-limit", help="seconds before the incumbent is returned")
    ] = _TOPOLOGY_DEFAULTS["time_limit_s"],
    out: OutOpt = Path("results"),
    seed: SeedOpt = None,
    set_: SetOpt = None,
    force: ForceOpt = False,
) -> None:
    """Plan the degree-capped communication topology of eq (8) by branch-and-bound.

    With SCENARIO the weights are mission_ij · dis_ij of the desired formation and the results go
    to `OUT/<scenario>/topology/`. With --weights W.csv any swarm can be planned; results go to
    OUT/topology/ (edges.csv: i, j, weight, 0-based; summary.json: cost, bound, optimal, nodes,
    seconds, cap, maximal).
    """
    if (scenario is None) == (weights is None):
        fail("give either SCENARIO or --weights W.csv (not both)")
    if scenario is not None:
        _run(("topology",), load(scenario, seed, set_, out, force), out)
        return
    from dtrepro.topology_io import plan_from_csv

    try:
        summary = plan_from_csv(weights, cap, maximal, time_limit, Path(out) / "topology")
    except (ValueError, OSError) as exc:
        fail(str(exc))
        raise
    state = "optimal" if summary["optimal"] else f"gap {summary['gap']:.2%}"
    console.print(
        f"[green]topology[/]: cost {summary['cost']:.6g} ({state}), {summary['nodes']} nodes, "
        f"{summary['seconds']:.3f} s → {Path(out) / 'topology'}",
        highlight=False,
    )


@app.command("simulate")
def simulate_cmd(
    scenario: ScenarioArg,
    variant: Annotated[
        str,
        typer.Option(
            "--variant",
            help="dt (twins + matching), no-dt (the paper's baseline without DT models: nominal "
            "model, no flow estimate, exchange every step), no-dt-model (the twin's model, "
            "exchange every step), no-dt-rejection (no-dt with a disturbance observer or integral "
            "action: the conventional baseline that rejects a current), no-matching and matching "
            "(the changing-environment pair), comma-separated, or all",
        ),
    ] = "all",
    figures: Annotated[
        bool,
        typer.Option("--figures/--no-figures", help="draw the figures (or later: dtrepro figures)"),
    ] = True,
    all_figures: Annotated[
        bool,
        typer.Option(
            "--all-figures",
            help="also one file per panel and the Fig 2 layout for the changing-scenario runs "
            "(default: the analogues of the paper's figures)",
        ),
    ] = False,
    out: OutOpt = Path("results"),
    seed: SeedOpt = None,
    set_: SetOpt = None,
    force: ForceOpt = False,
) -> None:
    """Run the closed loop (eq 9-20); write `OUT/<scenario>/sim/<variant>/` and the figures.

    Figures are drawn in worker processes while the next variant is simulated
    ($DTREPRO_FIGURE_WORKERS, default 2).
    """
    from functools import partial

    from dtrepro.stages import SIM_VARIANTS

    variants = SIM_VARIANTS if variant == "all" else tuple(v.strip() for v in variant.split(","))
    bad = [v for v in variants if v not in SIM_VARIANTS]
    if bad:
        fail(f"--variant: unknown {', '.join(bad)}; use {', '.join(SIM_VARIANTS)} or all")
    cfg = load(scenario, seed, set_, out, force)
    from dtrepro.stages import simulate as sim_stage

    _run(
        ("sim",),
        cfg,
        out,
        functions={"sim": partial(sim_stage.run, variants=variants)},
        variants=variants,
        figure_set=("all" if all_figures else "paper") if figures else "none",
    )


@app.command("figures")
def figures_cmd(
    scenario: ScenarioArg,
    out: OutOpt = Path("results"),
    seed: SeedOpt = None,
    set_: SetOpt = None,
    all_figures: Annotated[
        bool,
        typer.Option(
            "--all",
            help="also one file per closed-loop panel and the Fig 2 layout for the "
            "changing-scenario runs",
        ),
    ] = False,
    force: ForceOpt = False,
) -> None:
    """Re-draw every figure of a scenario from its artifacts (no simulation is run).

    Each figure is drawn with the config its artifacts were computed from (the manifest's):
    `--set` and `--seed` only name the scenario folder, they never restyle a figure.
    """
    from dtrepro.runner import redraw_figures

    cfg = load(scenario, seed, set_, force=force)
    try:
        paths = redraw_figures(Path(out) / cfg.name, "all" if all_figures else "paper")
    except FileNotFoundError as exc:
        fail(str(exc))
        raise
    console.print(f"[green]{cfg.name}[/]: {len(paths)} figure files", highlight=False)


@app.command("energy")
def energy(
    scenario: ScenarioArg,
    out: OutOpt = Path("results"),
    seed: SeedOpt = None,
    set_: SetOpt = None,
    force: ForceOpt = False,
) -> None:
    """Communication energy E_total of the twin vs no-twin exchange; write energy/ artifacts."""
    _run(("energy",), load(scenario, seed, set_, out, force), out)


@app.command("run")
def run(
    scenario: ScenarioArg,
    out: OutOpt = Path("results"),
    seed: SeedOpt = None,
    set_: SetOpt = None,
    force: ForceOpt = False,
    reuse_from: Annotated[
        Path | None,
        typer.Option(
            "--reuse-from",
            help="another run's --out: copy the stages whose outputs there were computed from "
            "this config's view and seed by this code (e.g. the flow estimate when only comm "
            "changes) instead of running them",
        ),
    ] = None,
    figures: Annotated[
        bool,
        typer.Option("--figures/--no-figures", help="draw the figures (or later: dtrepro figures)"),
    ] = True,
) -> None:
    """Run every stage of a scenario in order (flow, topology, sim, energy), then check thresholds.

    With `flow.survey.source: swarm` the order is topology, survey, flow, sim, energy. Figures
    are drawn in worker processes as soon as the artifacts they read are written. Exits 1 if a
    threshold of the config fails (the table says which).
    """
    from dtrepro.stages import pipeline

    cfg = load(scenario, seed, set_, out, force)
    _run(pipeline(cfg), cfg, out, reuse_from=reuse_from,
         figure_set="paper" if figures else "none")
    if not _print_check(cfg, out):
        raise typer.Exit(1)


def _print_table(table: Table) -> None:
    """Print ``table`` on stdout: to a terminal at its width, elsewhere (a pipe, a log file) at
    the table's natural width, so no cell is wrapped or cut at 80 columns."""
    if out_console.is_terminal:
        out_console.print(table)
    else:
        Console(width=NATURAL_WIDTH).print(table)


NATURAL_WIDTH = 10_000
"""Columns of the console that prints a table to a pipe or file: wider than any table row."""


def _print_check(cfg: Scenario, out: Path) -> bool:
    """Print the thresholds table (and the stages whose results belong to another run); True if
    every metric passes and all of them belong to one consistent run of ``cfg``."""
    from dtrepro.check import check_scenario, gate_passed, mixed_stages

    rows = check_scenario(cfg, Path(out) / cfg.name)
    table = Table(title=f"{cfg.name}: metrics vs thresholds")
    table.add_column("metric", overflow="fold")  # a name is wrapped on a terminal, never cut
    for col in ("ours", "bound", "paper", "result"):
        table.add_column(col)
    styles = {"pass": "[green]pass[/]", "FAIL": "[red]FAIL[/]",
              "expected fail": "[yellow]expected fail[/]",
              "unexpected pass": "[magenta]unexpected pass[/]"}
    for r in sorted(rows, key=lambda row: not row.gates):
        value = "—" if r.value is None else f"{r.value:.4g}"
        detail = r.note if r.gates else (r.note or r.reason)
        table.add_row(r.metric, value, f"{r.op} {r.bound:g}", r.paper,
                      f"{styles[r.status]} {detail}".rstrip())
    _print_table(table)
    marked = [r for r in rows if not r.gates]
    if marked:
        surprises = sum(r.passed for r in marked)
        out_console.print(
            f"{len(marked)} threshold(s) marked expected: fail (not gating); "
            f"{surprises} of them passed unexpectedly",
            highlight=False,
        )
    mixed = mixed_stages(rows)
    if mixed:
        console.print(
            f"[bold red]mixed results:[/] {'; '.join(f'{k}: {v}' for k, v in mixed.items())}",
            highlight=False,
            soft_wrap=True,
        )
    return gate_passed(rows)


@app.command("check")
def check(
    scenario: ScenarioArg,
    out: OutOpt = Path("results"),
    seed: SeedOpt = None,
    set_: SetOpt = None,
    force: ForceOpt = False,
) -> None:
    """Compare `OUT/<scenario>/**/metrics.json` with the thresholds; exit 1 if any fails.

    Every metric must belong to one consistent run of this config and seed (the manifest's
    record of each stage and the artifacts' SHA-256); metrics of stages that do not fail, and the
    stages are named.
    """
    cfg = load(scenario, seed, set_, force=force)
    if not (Path(out) / cfg.name).is_dir():
        fail(f"no results for {cfg.name} under {out}: run `dtrepro run {scenario}` first")
    if not _print_check(cfg, out):
        raise typer.Exit(1)


@app.command("sweep")
def sweep_cmd(
    sweep_file: Annotated[
        Path, typer.Argument(help="the sweep YAML file (its keys: above)", show_default=False)
    ],
    out: OutOpt = Path("results"),
    workers: Annotated[
        int | None,
        typer.Option("--workers", min=1, help="points run at once (default: all cores)"),
    ] = None,
    executor: Annotated[
        str,
        typer.Option("--executor", help="local (processes) or dask (a LocalCluster of --workers)"),
    ] = "local",
    scheduler: Annotated[
        str | None,
        typer.Option("--scheduler", help="tcp://HOST:PORT of a dask.distributed scheduler"),
    ] = None,
    force: Annotated[
        bool, typer.Option("--force", help="rerun every point, even finished ones")
    ] = False,
) -> None:
    """Run many pipeline runs (points) over seeds and config keys; tabulate their metrics.

    Each point is `dtrepro run SCENARIO --seed S --set k=v ...` in its own process (BLAS and
    figures on one thread), written to `OUT/sweeps/<name>/points/<point-id>/`. Finished points
    with the same config and code are reused (`--force` reruns them); a failed, killed or timed-out
    point is recorded with its reason and the sweep goes on. Writes `points.csv` (one row per
    point: status, overrides `set:`, every metric `m:<stage>:<key>`, every threshold `pass:`),
    `summary.csv` (per scenario and swept value: mean, std, 5/50/95 % percentiles, pass rate),
    `sweep.json` and, for 1-D grids, case lists and 2-D grids, figures. Exits 1 if a point failed
    or timed out.

    Sweep file keys: **name** (slug); **scenarios** (names or YAML paths); **seeds** (a list, or
    `{first, count}`; omitted: the config seed); **set** (list of `key.path=value` for every
    point); **grid** (key path: list of values; Cartesian product); **random** (`count`, `seed`,
    and per key path `{uniform: [lo, hi]}`, `{loguniform: [lo, hi]}` or `{choice: [...]}`);
    **cases** (list of override lists, one group of points each, `[]` = unchanged);
    **timeout_s** (per point, default 900).
    """
    from dtrepro.sweep import Executor, SweepError, run_sweep

    if executor not in ("local", "dask"):
        fail(f"--executor {executor!r}: use local or dask")
    chosen = Executor("dask" if scheduler else executor, workers, scheduler)  # type: ignore[arg-type]
    try:
        result = run_sweep(sweep_file, out, chosen, force, progress_factory())
    except SweepError as exc:
        fail(str(exc))
        raise
    counts = ", ".join(f"{n} {status}" for status, n in result.counts.items() if n)
    console.print(
        f"[green]sweep[/]: {len(result.rows)} points ({counts}; {result.reused} reused) → "
        f"{result.directory}",
        highlight=False,
    )
    if result.counts["failed"] or result.counts["timeout"]:
        raise typer.Exit(1)


@app.command("report")
def report_cmd(
    scenario: Annotated[
        str,
        typer.Argument(help="pool | lake | sea, a YAML path, or all", show_default=False),
    ],
    sweep: Annotated[
        Path | None,
        typer.Option("--sweep", help="seeds sweep directory (DIR/sweeps/<name>, has points.csv)"),
    ] = None,
    readings: Annotated[
        Path | None, typer.Option("--readings", help="readings sweep directory (points.csv)")
    ] = None,
    embed: Annotated[
        bool, typer.Option("--embed", help="embed the figures (one movable HTML file)")
    ] = False,
    oceans: Annotated[
        Path | None,
        typer.Option("--oceans", help="ocean benchmark directory (bench/flow_oceans.py --out "
                     "DIR, has summary.md): its tables and verdicts"),
    ] = None,
    channel: Annotated[
        Path | None,
        typer.Option("--channel", help="channel sweep directory (dtrepro sweep "
                     "sweeps/channel.yaml): the energy claim on the acoustic channel"),
    ] = None,
    out: OutOpt = Path("results"),
) -> None:
    """Write `OUT/report/index.html` and `report.md`: the paper's claims against ours (config
    seed, pass rate and 5-95 % band over `--sweep`), the readings table (`--readings`), the
    random- and out-of-class-ocean benchmark (`--oceans`), the energy claim on the acoustic
    channel (`--channel`), the manifest summary, every figure and the paper-mapping text of each
    equation.
    """
    from dtrepro.config import BUILTIN_SCENARIOS
    from dtrepro.report import ReportError, write_report

    names = BUILTIN_SCENARIOS if scenario == "all" else (scenario,)
    try:
        html_path, md_path = write_report(names, out, sweep, readings, embed,
                                          oceans_dir=oceans, channel_dir=channel)
    except (ConfigError, ReportError, OSError) as exc:
        fail(str(exc))
        raise
    console.print(f"[green]report[/]: {html_path} and {md_path.name}", highlight=False)


for _command in app.registered_commands:
    _command.callback = user_input_boundary(_command.callback)


def main() -> None:  # pragma: no cover - console entry
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
