"""Provenance (issue 12): stages know what they were computed from, results never mix silently,
the manifest is consistent with the files after a kill, and identical runs are byte-identical.

The scenarios run the pool's CI profile through the CLI: a stale `simulate` over a full run, a run
with another seed killed mid-way over an earlier result, two seeds into one ``--out``, and a
``figures --set`` that must not restyle what the simulation never used.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from dtrepro.cli import app
from dtrepro.config import load_scenario
from dtrepro.runner import (
    ProvenanceError,
    check_inputs,
    read_manifest,
    run_stage,
    stage_hash,
    verify_results,
)

CI = [
    *("--set", "flow.survey.duration_s=30"),
    *("--set", "sim.horizon_s=20"),
    *("--set", "change.time_s=12"),
]
NOT_COMPARED = {"manifest.json", "timing.json"}  # the only places wall times live

runner = CliRunner()


@pytest.fixture(autouse=True)
def wide_console(monkeypatch):
    """No console wrapping of long messages (the CliRunner is not a terminal: 80 columns)."""
    from dtrepro import cli as cli_module

    monkeypatch.setattr(cli_module.console, "width", 10_000)


def cli(*args: str):
    return runner.invoke(app, [*args])


def one_line_error(result) -> str:
    """The refusal's message, asserted to be one line with exit code 2 and no traceback."""
    assert result.exit_code == 2, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1, result.output
    assert "Traceback" not in result.output
    return lines[0]


def files(scenario_dir: Path) -> dict[str, bytes]:
    return {
        p.relative_to(scenario_dir).as_posix(): p.read_bytes()
        for p in sorted(scenario_dir.rglob("*"))
        if p.is_file() and p.name not in NOT_COMPARED
    }


@pytest.fixture(scope="module")
def full_run(pool_run_with) -> Path:
    out, result = pool_run_with(CI)
    assert result.exit_code in (0, 1), result.output
    return out


def copy_of(full_run: Path, tmp_path: Path) -> Path:
    shutil.copytree(full_run, tmp_path / "out")
    return tmp_path / "out"


@pytest.mark.xdist_group("pool_ci_run")  # one worker runs the short pool run (pool_run_with)
def test_two_identical_runs_are_byte_identical_figures_included(full_run, tmp_path):
    again = cli("run", "pool", "--out", str(tmp_path), *CI)
    assert again.exit_code in (0, 1), again.output
    a, b = files(full_run / "pool"), files(tmp_path / "pool")
    assert sorted(a) == sorted(b)
    assert any(name.endswith(".png") for name in a) and any(name.endswith(".pdf") for name in a)
    assert [name for name in a if a[name] != b[name]] == []


@pytest.mark.xdist_group("pool_ci_run")  # one worker runs the short pool run (pool_run_with)
def test_manifest_records_what_each_stage_read(full_run):
    cfg = load_scenario("pool", CI[1::2])
    manifest = read_manifest(full_run / "pool")
    stages = manifest["stages"]
    assert set(stages) == {"flow", "topology", "sim", "energy"}
    current = manifest["configs"][stages["sim"]["config_hash"]]
    for name, entry in stages.items():
        assert entry["stage_hash"] == stage_hash(current, name)
        assert entry["figures"], name  # every stage has a figure, drawn by the runner
    assert stages["sim"]["seed"] == cfg.seed and stages["topology"]["seed"] is None
    assert set(stages["sim"]["inputs"]) == {"flow/alpha.json", "topology/edges.csv"}
    assert stages["energy"]["inputs"]["sim/dt/ledger.csv"] == (
        stages["sim"]["artifacts"]["sim/dt/ledger.csv"]
    )
    assert verify_results(cfg, full_run / "pool") == {}


@pytest.mark.xdist_group("pool_ci_run")  # one worker runs the short pool run (pool_run_with)
def test_stale_simulation_is_caught_by_check_and_refused_by_energy(full_run, tmp_path):
    """After a full run, `simulate --set sim.horizon_s=...` leaves the other stages' files: check
    names the stages that disagree (exit non-zero) and energy refuses the other ledgers."""
    out = copy_of(full_run, tmp_path)
    short = [*CI[:2], "--set", "sim.horizon_s=14", *CI[4:]]
    res = cli("simulate", "pool", "--out", str(out), "--no-figures", *short)
    assert res.exit_code == 0, res.output
    check = cli("check", "pool", "--out", str(out), *CI)
    assert check.exit_code != 0
    assert "mixed results" in check.output and "sim:" in check.output
    assert "energy:" in check.output  # computed from ledgers that have changed since
    assert "flow:" not in check.output.split("mixed results")[1]
    line = one_line_error(cli("energy", "pool", "--out", str(out), *CI))
    assert line.startswith("error: energy:") and "sim.horizon_s" in line
    assert cli("energy", "pool", "--out", str(out), *short).exit_code == 0  # consistent: fine
    assert cli("check", "pool", "--out", str(out), *short).exit_code in (0, 1)
    assert verify_results(load_scenario("pool", short[1::2]), out / "pool") == {}


@pytest.mark.xdist_group("pool_ci_run")  # one worker runs the short pool run (pool_run_with)
def test_another_seed_into_the_same_out_is_refused_and_named(full_run, tmp_path):
    out = copy_of(full_run, tmp_path)
    res = cli("estimate-flow", "pool", "--out", str(out), "--seed", "7", *CI)
    assert res.exit_code == 0, res.output
    check = cli("check", "pool", "--out", str(out), *CI)
    assert check.exit_code != 0 and "flow:" in check.output and "seed" in check.output
    line = one_line_error(cli("simulate", "pool", "--out", str(out), *CI))
    assert line.startswith("error: sim:") and "flow/alpha.json" in line and "seed" in line
    # the seed-7 flow beside the earlier seed's sim: with --seed 7 the sim stage is the stranger
    check7 = cli("check", "pool", "--out", str(out), "--seed", "7", *CI)
    assert check7.exit_code != 0 and "sim:" in check7.output


@pytest.mark.xdist_group("pool_ci_run")  # one worker runs the short pool run (pool_run_with)
def test_a_killed_run_leaves_a_manifest_that_claims_nothing_it_did_not_finish(full_run, tmp_path):
    """A `--seed 7` run killed while simulating over an earlier result: the manifest no longer
    claims the sim stage, and check (either seed) refuses the mix."""
    out = copy_of(full_run, tmp_path)
    cmd = [sys.executable, "-m", "dtrepro.cli", "run", "pool", "--out", str(out), "--seed", "7",
           *CI]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    deadline = time.monotonic() + 300
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            stages = read_manifest(out / "pool").get("stages", {})
            if "sim" not in stages:  # the sim stage has started (its entry is dropped first)
                break
            time.sleep(0.05)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert not list((out / "pool").rglob("*.tmp"))  # no temporary files after SIGKILL
    manifest = read_manifest(out / "pool")
    if proc.returncode == 0:  # pragma: no cover - the run finished before it could be killed
        pytest.skip("the run finished before the kill")
    assert "sim" not in manifest["stages"] and manifest["stages"]["flow"]["seed"] == 7
    for seed in ([], ["--seed", "7"]):
        check = cli("check", "pool", "--out", str(out), *seed, *CI)
        assert check.exit_code != 0 and "sim:" in check.output


@pytest.mark.xdist_group("pool_ci_run")  # one worker runs the short pool run (pool_run_with)
def test_an_interrupted_stage_is_not_recorded(full_run, tmp_path):
    out = copy_of(full_run, tmp_path)
    cfg = load_scenario("pool", CI[1::2])

    def dies_half_way(cfg, ctx):
        ctx.writer.json("metrics.json", {"energy.dt_J": 1.0})
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_stage("energy", dies_half_way, cfg, out)
    assert "energy" not in read_manifest(out / "pool")["stages"]
    assert "energy" in verify_results(cfg, out / "pool")


@pytest.mark.xdist_group("pool_ci_run")  # one worker runs the short pool run (pool_run_with)
def test_an_input_changed_on_disk_is_refused(full_run, tmp_path):
    out = copy_of(full_run, tmp_path)
    cfg = load_scenario("pool", CI[1::2])
    edges = out / "pool" / "topology" / "edges.csv"
    edges.write_text(edges.read_text() + "")  # same bytes: accepted
    assert set(check_inputs("sim", cfg, out / "pool")) == {"flow/alpha.json", "topology/edges.csv"}
    edges.write_text(edges.read_text() + "0,1,1,1,256\n")
    with pytest.raises(ProvenanceError, match=r"^sim: its input topology/edges.csv changed"):
        check_inputs("sim", cfg, out / "pool")


def test_energy_needs_the_simulated_ledgers(tmp_path):
    res = cli("plan-topology", "pool", "--out", str(tmp_path), *CI)
    assert res.exit_code == 0, res.output
    line = one_line_error(cli("energy", "pool", "--out", str(tmp_path), *CI))
    assert "ledger.csv is missing: run the 'sim' stage first" in line


@pytest.mark.xdist_group("pool_ci_run")  # one worker runs the short pool run (pool_run_with)
def test_figures_use_the_config_the_artifacts_were_computed_from(full_run, tmp_path):
    """`figures --set comm.sync_s=2` must not shade sync windows the simulation never used: the
    figures are drawn from the manifest's config, byte-identical to the run's."""
    out = copy_of(full_run, tmp_path)
    before = {k: v for k, v in files(out / "pool").items() if "/fig_" in f"/{k}"}
    res = cli("figures", "pool", "--out", str(out), "--set", "comm.sync_s=2", *CI)
    assert res.exit_code == 0, res.output
    after = {k: v for k, v in files(out / "pool").items() if "/fig_" in f"/{k}"}
    assert sorted(after) == sorted(before)
    assert [k for k in before if before[k] != after[k]] == []
    manifest = json.loads((out / "pool" / "manifest.json").read_text())
    assert all(entry["figures"] for entry in manifest["stages"].values())


class ReadRecorder:
    """A config stand-in that records which top-level sections are read."""

    def __init__(self, cfg) -> None:
        object.__setattr__(self, "_cfg", cfg)
        object.__setattr__(self, "sections_read", set())

    def __getattr__(self, name: str):
        self.sections_read.add(name)
        return getattr(self._cfg, name)


@pytest.mark.parametrize(
    ("stage", "overrides"),
    [
        ("flow", ()),
        ("topology", ()),
        ("survey", ("flow.survey.source=swarm", "flow.survey.duration_s=2",
                     "flow.estimator.family.segment_s=[1.0]")),
        ("sim", ()),
        ("energy", ()),
    ],
)
@pytest.mark.xdist_group("pool_ci_run")  # one worker runs the short pool run (pool_run_with)
def test_each_stage_reads_exactly_the_sections_it_declares(full_run, tmp_path, stage, overrides):
    """The declared sections are the provenance of a stage's outputs: a section it read but did
    not declare would let results of another config pass as this one's."""
    from functools import partial

    from dtrepro.runner import ArtifactWriter, StageContext, stage_rng
    from dtrepro.stages import SPECS, STAGES

    out = copy_of(full_run, tmp_path)
    cfg = load_scenario("pool", (*CI[1::2], *overrides))
    spec = SPECS[stage]
    sdir = out / "pool"
    fn = partial(STAGES["sim"], variants=("dt",)) if stage == "sim" else STAGES[stage]
    namespace = spec.rng_namespace or stage
    ctx = StageContext(cfg, sdir, stage, ArtifactWriter(sdir / stage, base=sdir),
                       stage_rng(cfg.seed, namespace), rng_namespace=namespace)
    recorder = ReadRecorder(cfg)
    fn(recorder, ctx)
    read = recorder.sections_read - {"name", "seed"}
    assert read == set(spec.sections)


_KERNEL_VARS = ("NPY_DISABLE_CPU_FEATURES", "OPENBLAS_CORETYPE")
_KERNEL_PROBE = """
import json, os, sys
import dtrepro, numpy
from numpy._core._multiarray_umath import __cpu_features__ as features
from dtrepro.runner import environment_knobs
names = sys.argv[1:]
print(json.dumps({"env": {k: os.environ.get(k) for k in names}, "manifest": environment_knobs(),
                  "avx512_loops": bool(features.get("X86_V4"))}))
"""


def _kernel_probe(**extra: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in _KERNEL_VARS} | extra
    proc = subprocess.run([sys.executable, "-c", _KERNEL_PROBE, *_KERNEL_VARS], env=env,
                          capture_output=True, text=True, check=True,
                          cwd=Path(__file__).resolve().parent.parent)
    return json.loads(proc.stdout)


@pytest.mark.skipif(os.uname().machine not in ("x86_64", "AMD64"), reason="x86-64 kernels only")
def test_import_holds_numpy_and_openblas_to_their_avx2_paths_and_the_manifest_says_so():
    """The goldens are the same bytes on an AVX-512 CPU (this machine) as on the AVX2 machines that
    wrote them: importing dtrepro turns numpy's AVX-512 loops off and holds OpenBLAS to its
    Haswell kernel (where the CPU has AVX2 and FMA); a user's own setting is kept; the manifest
    records both."""
    from dtrepro import _cpu_flags

    probe = _kernel_probe()
    assert probe["env"]["NPY_DISABLE_CPU_FEATURES"] == "X86_V4 AVX512_ICL AVX512_SPR"
    assert probe["avx512_loops"] is False  # numpy honours it
    expected_core = "Haswell" if {"avx2", "fma"} <= _cpu_flags() else None
    assert probe["env"]["OPENBLAS_CORETYPE"] == expected_core
    for key, value in probe["env"].items():
        assert probe["manifest"].get(key) == value
    assert probe["manifest"]["OPENBLAS_NUM_THREADS"] == "1"
    mine = _kernel_probe(OPENBLAS_CORETYPE="Zen", NPY_DISABLE_CPU_FEATURES="AVX512_SPR")
    assert mine["env"] == {"NPY_DISABLE_CPU_FEATURES": "AVX512_SPR", "OPENBLAS_CORETYPE": "Zen"}


def test_version_option_prints_the_version_the_manifest_records():
    """``dtrepro --version`` prints ``dtrepro <version>`` (exit 0), the manifest's
    ``versions.dtrepro``; the real entry point says the same."""
    from typer.testing import CliRunner

    from dtrepro.cli import app
    from dtrepro.runner import package_versions

    expected = f"dtrepro {package_versions()['dtrepro']}"
    res = CliRunner().invoke(app, ["--version"])
    assert res.exit_code == 0, res.output
    assert res.stdout.strip() == expected
    proc = subprocess.run([sys.executable, "-m", "dtrepro.cli", "--version"], capture_output=True,
                          text=True, cwd=Path(__file__).resolve().parent.parent)
    assert proc.returncode == 0 and proc.stdout.strip() == expected, proc.stderr
