"""Packaging: the scenario YAMLs ship inside the package and an installed wheel runs anywhere.

``configs/{pool,lake,sea}.yaml`` (the project layout's name) are relative symlinks to
``dtrepro/scenarios/``, the files the wheel carries as package data. The slow test builds the
wheel from a copy of the sources, installs it into a fresh venv (the dependencies come from the
running interpreter's site-packages through a ``.pth`` line, so nothing but the ``wheel`` build
helper is installed) and runs ``dtrepro plan-topology pool`` from another directory without
``PYTHONPATH``: ~30 s, so it is marked ``slow``.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from dtrepro.config import BUILTIN_SCENARIOS, SCENARIO_DIR, load_scenario, scenario_path

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name", BUILTIN_SCENARIOS)
def test_scenarios_resolve_inside_the_package(name):
    path = scenario_path(name)
    assert path.parent == SCENARIO_DIR == REPO / "dtrepro" / "scenarios"
    assert load_scenario(name).name == name


@pytest.mark.parametrize("name", BUILTIN_SCENARIOS)
def test_configs_are_relative_symlinks_to_the_packaged_files(name):
    link = REPO / "configs" / f"{name}.yaml"
    assert link.is_symlink()
    assert not Path(os.readlink(link)).is_absolute()
    assert link.resolve() == (SCENARIO_DIR / f"{name}.yaml").resolve()


def test_pyproject_ships_the_scenarios_as_package_data():
    text = (REPO / "pyproject.toml").read_text()
    assert 'dtrepro = ["scenarios/*.yaml"]' in text


def _run(cmd: list[str], cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess:
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    assert proc.returncode == 0, (cmd, proc.stdout[-2000:], proc.stderr[-2000:])
    return proc


@pytest.mark.slow
def test_wheel_installed_in_a_fresh_venv_runs_from_another_directory(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, src / name)
    shutil.copytree(
        REPO / "dtrepro", src / "dtrepro", ignore=shutil.ignore_patterns("__pycache__", "*.pyc")
    )
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", str(venv)], tmp_path, env)
    python = venv / "bin" / "python"
    purelib = Path(
        _run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
             tmp_path, env).stdout.strip()
    )
    (purelib / "_dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    pip = [str(python), "-m", "pip", "--disable-pip-version-check", "-q"]
    _run([*pip, "install", "--no-deps", "wheel"], tmp_path, env)  # setuptools < 70 needs it
    dist = tmp_path / "dist"
    _run([*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", str(dist), str(src)],
         tmp_path, env)
    (wheel,) = dist.glob("dtrepro-*.whl")
    _run([*pip, "install", "--no-deps", str(wheel)], tmp_path, env)

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    where = _run(
        [str(python), "-c", "import dtrepro.config as c; print(c.scenario_path('pool'))"],
        elsewhere, env,
    ).stdout.strip()
    assert Path(where) == purelib / "dtrepro" / "scenarios" / "pool.yaml"
    proc = _run([str(venv / "bin" / "dtrepro"), "plan-topology", "pool", "--out", "X"],
                elsewhere, env)
    assert "pool/topology" in proc.stderr
    assert (elsewhere / "X" / "pool" / "topology" / "summary.json").is_file()
