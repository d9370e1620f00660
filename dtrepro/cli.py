"""Command-line interface (typer), thin over the library and the stage runner.

Every scenario command takes ``SCENARIO`` (``pool``, ``lake``, ``sea`` or a YAML path), ``--out``
(default ``results/``), ``--seed`` and repeated ``--set key.path=value`` overrides. Results go to
``OUT/<scenario>/<stage>/`` and ``OUT/<scenario>/manifest.json``. Bad input exits with code 2 and a
one-line message; a failed ``check`` exits with 1.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table

from dtrepro.config import ConfigError, Scenario, load_scenario

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help=(
        "Reproduce 'Digital Twin-Driven Swarm of AUVs for Marine Exploration' (Yan et al.) in "
        "simulation. Stages: estimate-flow (eq 2-7), plan-topology (eq 8), simulate (eq 9-20), "
        "energy (E_total); `run` does them all, `check` compares metrics with the thresholds."
    ),
)
console = Console(stderr=True)
out_console = Console()

ScenarioArg = Annotated[
    str, typer.Argument(help="pool | lake | sea, or a path to a scenario YAML file", show_default=False)
]
OutOpt = Annotated[Path, typer.Option("--out", help="output directory")]
SeedOpt = Annotated[int | None, typer.Option("--seed", help="root seed (default: the config's)")]
SetOpt = Annotated[
    list[str] | None,
    typer.Option("--set", help="override a config value, e.g. --set sim.horizon_s=60 (repeatable)"),
]


def fail(message: str, code: int = 2) -> None:
    console.print(f"[bold red]error:[/] {message}", highlight=False)
    raise typer.Exit(code)


def load(scenario: str, seed: int | None, overrides: list[str] | None) -> Scenario:
    try:
        return load_scenario(scenario, overrides or (), seed)
    except ConfigError as exc:
        fail(str(exc))
        raise  # unreachable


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


def _run(stage: str, cfg: Scenario, out: Path) -> dict[str, Any]:
    from dtrepro import runner
    from dtrepro.stages import STAGES

    try:
        info = runner.run_stage(stage, STAGES[stage], cfg, out, progress_factory())
    except FileNotFoundError as exc:
        fail(str(exc))
        raise
    console.print(
        f"[green]{cfg.name}/{stage}[/]: {len(info['artifacts'])} artifacts in "
        f"{info['seconds']:.2f} s → {Path(out) / cfg.name / stage}",
        highlight=False,
    )
    return info


@app.command("estimate-flow")
def estimate_flow(
    scenario: ScenarioArg, out: OutOpt = Path("results"), seed: SeedOpt = None, set_: SetOpt = None
) -> None:
    """Estimate the 3-D flow field (eq 2-7) from the AUVs' motion; write flow/ artifacts and figures."""
    _run("flow", load(scenario, seed, set_), out)


@app.command("energy")
def energy(
    scenario: ScenarioArg, out: OutOpt = Path("results"), seed: SeedOpt = None, set_: SetOpt = None
) -> None:
    """Communication energy E_total of the twin vs no-twin exchange; write energy/ artifacts."""
    _run("energy", load(scenario, seed, set_), out)


@app.command("run")
def run(
    scenario: ScenarioArg, out: OutOpt = Path("results"), seed: SeedOpt = None, set_: SetOpt = None
) -> None:
    """Run every stage of a scenario in order, then print the threshold check."""
    from dtrepro.stages import PIPELINE

    cfg = load(scenario, seed, set_)
    for stage in PIPELINE:
        _run(stage, cfg, out)
    _print_check(cfg, out)


def _print_check(cfg: Scenario, out: Path) -> bool:
    from dtrepro.check import check_scenario

    rows = check_scenario(cfg, Path(out) / cfg.name)
    table = Table(title=f"{cfg.name}: metrics vs thresholds")
    for col in ("metric", "ours", "bound", "paper", "result"):
        table.add_column(col)
    for r in rows:
        value = "—" if r.value is None else f"{r.value:.4g}"
        verdict = "[green]pass[/]" if r.passed else f"[red]FAIL[/] {r.note}"
        table.add_row(r.metric, value, f"{r.op} {r.bound:g}", r.paper, verdict)
    out_console.print(table)
    return all(r.passed for r in rows)


@app.command("check")
def check(
    scenario: ScenarioArg, out: OutOpt = Path("results"), seed: SeedOpt = None, set_: SetOpt = None
) -> None:
    """Compare OUT/<scenario>/**/metrics.json with the config's thresholds; exit 1 if any fails."""
    cfg = load(scenario, seed, set_)
    if not (Path(out) / cfg.name).is_dir():
        fail(f"no results for {cfg.name} under {out}: run `dtrepro run {scenario}` first")
    if not _print_check(cfg, out):
        raise typer.Exit(1)


def main() -> None:  # pragma: no cover - console entry
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
