"""A corpus of malformed inputs: each one is refused with exit 2 and one line naming the field.

Every case runs in-process through the CLI (typer's CliRunner) as ``estimate-flow`` into a fresh
``--out`` inside a fresh working directory and asserts: exit code 2, exactly one line on stderr
(nothing on stdout) even on a 40-column terminal, the dotted field (or the file, or the option)
named, no traceback, and nothing written at all (neither under ``--out`` nor beside it). A few
cases go through a subprocess to show the real entry point behaves the same, and the last tests
show the difference between bad input (exit 2, one line) and a bug (exit 1, traceback).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from dtrepro.config import scenario_path

runner = CliRunner()
POOL_TEXT = scenario_path("pool").read_text()


def _s(*pairs: str) -> list[str]:
    """``--set`` arguments for each ``key=value``."""
    return [arg for pair in pairs for arg in ("--set", pair)]


# (case id, CLI arguments after `estimate-flow`, text the one line must contain)
OVERRIDE_PATHS = [
    ("unknown-top-key", ["pool", *_s("nonsense.key=1")], "nonsense: unknown key"),
    ("unknown-nested-key", ["pool", *_s("flow.estimator.windowz=3")], "flow.estimator.windowz"),
    ("unknown-leaf-key", ["pool", *_s("sim.steps=10")], "sim.steps: unknown key"),
    ("index-out-of-range", ["pool", *_s("swarm.target_m.5=1")], "swarm.target_m.5: index 5"),
    ("list-index-out-of-range", ["pool", *_s("obstacles.7.radius_m=1")], "obstacles.7: index"),
    ("nested-index-out", ["pool", *_s("swarm.start_positions_m.4.0=1")], "start_positions_m.4"),
    ("negative-index", ["pool", *_s("swarm.target_m.-1=-0.5")], "swarm.target_m.-1: negative"),
    ("negative-list-index", ["pool", *_s("obstacles.-2.height_m=1")], "obstacles.-2: negative"),
    ("index-into-scalar", ["pool", *_s("seed.x.y=1")], "seed.x: seed is a single value"),
    ("index-into-number", ["pool", *_s("sim.dt_s.0=1")], "sim.dt_s.0: sim.dt_s is a single"),
    ("index-into-string", ["pool", *_s("name.first=x")], "name.first: name is a single"),
    ("word-as-index", ["pool", *_s("swarm.target_m.z=-0.5")], "swarm.target_m.z: a list needs"),
    ("no-equals", ["pool", *_s("sim.horizon_s")], "expected key.path=value"),
    ("empty-key", ["pool", *_s("=3")], "empty key"),
    ("empty-part", ["pool", *_s("sim..dt_s=0.1")], "empty part"),
    ("unparsable-value", ["pool", *_s("swarm.target_m=[1, 2")], "swarm.target_m: cannot parse"),
    ("duplicate-key-in-value", ["pool", *_s("sim={dt_s: 0.1, dt_s: 0.2}")], "sim.dt_s: key given"),
    ("section-replaced-by-number", ["pool", *_s("sim=3")], "sim: Input should be"),
]

TYPES_AND_FINITE = [
    ("bool-for-float", ["pool", *_s("sim.horizon_s=true")], "sim.horizon_s"),
    ("bool-for-int", ["pool", *_s("control.policy.rollouts=true")], "control.policy.rollouts"),
    ("float-for-int", ["pool", *_s("topology.cap=2.0")], "topology.cap"),
    ("int-for-bool", ["pool", *_s("topology.maximal=1")], "topology.maximal"),
    ("string-for-float", ["pool", *_s("sim.dt_s=fast")], "sim.dt_s"),
    ("numeric-string-for-int", ["pool", *_s("flow.estimator.windows_M='6'")], "windows_M"),
    ("string-for-bool", ["pool", *_s("obstacles.0.drifting=sometimes")], "obstacles.0.drifting"),
    ("list-for-float", ["pool", *_s("vehicle.plant.mass_kg=[13.5]")], "vehicle.plant.mass_kg"),
    ("short-vector", ["pool", *_s("swarm.target_m=[1, 2]")], "swarm.target_m"),
    ("inf-damping-factor", ["pool", *_s("vehicle.twin.linear_damping_factor=.inf")], "damping"),
    ("inf-backtrack", ["pool", *_s("flow.estimator.backtrack_damping_factor=.inf")], "backtrack"),
    ("nan-mass", ["pool", *_s("vehicle.plant.mass_kg=.nan")], "vehicle.plant.mass_kg"),
    ("minus-inf-yaw", ["pool", *_s("swarm.start_yaw_rad=-.inf")], "swarm.start_yaw_rad"),
    ("inf-threshold", ["pool", *_s("thresholds.0.bound=.inf")], "thresholds.0.bound"),
    ("nan-adcp", ["pool", *_s("flow.adcp_velocity_mps.1=.nan")], "flow.adcp_velocity_mps.1"),
    ("inf-horizon", ["pool", *_s("sim.horizon_s=.inf")], "sim.horizon_s"),
    ("inf-obstacle-height", ["pool", *_s("obstacles.1.height_m=.inf")], "obstacles.1.height_m"),
]

RANGES = [
    ("negative-mass", ["pool", *_s("vehicle.plant.mass_kg=-1")], "vehicle.plant.mass_kg"),
    ("zero-dt", ["pool", *_s("sim.dt_s=0")], "sim.dt_s"),
    ("zero-width", ["pool", *_s("flow.neuron_widths_m.2=0")], "flow.neuron_widths_m.2"),
    ("mass-drop-too-big", ["pool", *_s("change.mass_drop_fraction=0.9")], "mass_drop_fraction"),
    ("forgetting-above-one", ["pool", *_s("matching.forgetting=1.5")], "matching.forgetting"),
    ("zero-windows", ["pool", *_s("flow.estimator.windows_M=0")], "flow.estimator.windows_M"),
    ("zero-cap", ["pool", *_s("topology.cap=0")], "topology.cap"),
    ("negative-seed-option", ["pool", "--seed", "-1"], "seed"),
    ("negative-seed-set", ["pool", *_s("seed=-3")], "seed"),
    ("grid-of-one", ["pool", *_s("flow.grid_shape=[1, 19, 5]")], "flow.grid_shape.0"),
    ("negative-sigma", ["pool", *_s("sensors.depth_sigma_m=-0.01")], "sensors.depth_sigma_m"),
    ("unknown-literal", ["pool", *_s("flow.estimator.method=newton")], "flow.estimator.method"),
]

GEOMETRY = [
    ("same-start", ["pool", *_s("swarm.start_positions_m.2=[-0.9, 0.5, -0.3]")],
     "swarm.start_positions_m.2: starts at the same point as AUV 1"),
    ("change-auv-twice", ["pool", *_s("change.auvs=[3, 3]")], "change.auvs: AUV 3"),
    ("change-no-auv", ["pool", *_s("change.auvs=[]")], "change.auvs"),
    ("change-auv-zero", ["pool", *_s("change.auvs=[0]")], "change.auvs.0"),
    ("change-auv-beyond-n", ["pool", *_s("change.auvs=[2, 5]")], "change.auvs.1: names AUV 5"),
    ("change-after-horizon", ["pool", *_s("change.time_s=200")], "change.time_s"),
    ("change-at-horizon", ["pool", *_s("change.time_s=150")], "change.time_s"),
    ("change-depth-above-surface", ["pool", *_s("change.new_depth_m=0.1")], "change.new_depth_m"),
    ("obstacle-on-target", ["pool", *_s("obstacles.0.base_centre_m=[-0.9, 5.9, -1.0]")],
     "obstacles.0: lies within"),
    ("obstacle-on-start", ["pool", *_s("obstacles.1.base_centre_m=[0.9, 0.5, -1.0]")],
     "obstacles.1: lies within"),
    ("obstacle-on-desired", ["pool", *_s("obstacles.1.base_centre_m=[-1.5, 5.3, -1.0]")],
     "the desired position of AUV 3"),
    ("obstacle-35m-wide", ["pool", *_s("obstacles.0.radius_m=17.5")], "obstacles.0.radius_m"),
    ("target-above-surface", ["pool", *_s("swarm.target_m.2=0.5")], "swarm.target_m: z = 0.5"),
    ("target-at-surface", ["pool", *_s("swarm.target_m.2=0")], "swarm.target_m"),
    ("desired-above-surface", ["pool", *_s("swarm.ring_offsets_m.0=[1.8, 0.0, 0.3]",
                                           "swarm.ring_offsets_m.3=[-2.4, 0.5, 0.4]")],
     "swarm.ring_offsets_m.0: puts AUV 2"),
    ("offsets-all-zero", ["pool", *_s("swarm.ring_offsets_m=[[0,0,0],[0,0,0],[0,0,0],[0,0,0]]")],
     "swarm.ring_offsets_m: all offsets are zero"),
    ("two-auvs-one-point",
     ["pool", *_s("swarm.ring_offsets_m=[[1,0,0],[-1,0,0],[1,0,0],[-1,0,0]]")],
     "swarm.ring_offsets_m.1: gives the same desired point as AUV 1"),
    ("offsets-do-not-close", ["pool", *_s("swarm.ring_offsets_m.0=[1.9, 0, 0]")], "do not close"),
    ("starts-for-other-n", ["pool", *_s("swarm.start_positions_m=[[0,0,-1],[1,0,-1]]")],
     "swarm.start_positions_m: 2 start positions for 4 AUVs"),
    ("widths-for-other-p", ["pool", *_s("flow.neuron_widths_m=[1.6, 1.8]")],
     "flow.neuron_widths_m: 2 widths"),
    ("vortex-without-section", ["pool", *_s("flow.truth=vortex", "flow.vortex=null")],
     "flow.vortex"),
    ("vortex-lists-differ", ["pool", *_s("flow.vortex.core_radii_m=[1.5]")],
     "flow.vortex.core_radii_m"),
    ("sync-longer-than-window", ["pool", *_s("comm.sync_s=6")], "comm.sync_s"),
]

#: the start that reads flow.estimator.init_segment_s (its knob is refused under any other start)
_LOCAL_CURRENTS = ("flow.estimator.family.start=truth_layout",
                   "flow.estimator.start_strategy=local_currents")

SAMPLING_AND_CAP = [
    ("dt-above-horizon", ["pool", *_s("sim.dt_s=200")], "sim.dt_s: 200"),
    ("tiny-horizon", ["pool", *_s("sim.horizon_s=0.01")], "sim.dt_s"),
    ("tiny-survey", ["pool", *_s("flow.survey.duration_s=0.01")], "flow.survey.dt_s"),
    ("windows-beyond-survey", ["pool", *_s("flow.estimator.windows_M=5000")],
     "flow.estimator.windows_M: 5000 windows"),
    ("rollout-shorter-than-interval", ["pool", *_s("control.irl.rollout_s=0.01")],
     "control.irl.rollout_s"),
    ("interval-longer-than-rollout", ["pool", *_s("control.irl.interval_s=30")],
     "control.irl.rollout_s"),
    ("cap-one-for-four", ["pool", *_s("topology.cap=1")], "topology.cap: cap 1"),
    ("segment-longer-than-survey", ["lake", *_s("flow.survey.duration_s=2", *_LOCAL_CURRENTS,
                                                "flow.estimator.init_segment_s=100")],
     "flow.estimator.init_segment_s: 100.0 s gives 2000 survey steps"),
    ("segment-under-five-steps",
     ["sea", *_s(*_LOCAL_CURRENTS, "flow.estimator.init_segment_s=0.1")],
     "flow.estimator.init_segment_s"),
    # a knob whose gate is closed does nothing: refused by name
    ("start-strategy-under-the-data-start",
     ["pool", *_s("flow.estimator.start_strategy=local_currents")],
     "flow.estimator.start_strategy: has an effect only when family.start is 'truth_layout'"),
    ("segment-under-another-start", ["lake", *_s("flow.estimator.family.start=truth_layout",
                                                 "flow.estimator.init_segment_s=2")],
     "flow.estimator.init_segment_s: has an effect only when the start is 'local_currents'"),
]

SIZING = [
    ("grid-1e8-points", ["pool", *_s("flow.grid_shape=[1000, 1000, 100]")], "flow.grid_shape"),
    ("horizon-1e9", ["pool", *_s("sim.horizon_s=1e9")], "sim.horizon_s / sim.dt_s"),
    ("dt-1e-6", ["pool", *_s("sim.dt_s=1e-6")], "sim.horizon_s / sim.dt_s"),
    ("million-rollouts", ["pool", *_s("control.policy.rollouts=1000000")],
     "control.policy.rollouts"),
    ("survey-1e-7-steps", ["pool", *_s("flow.survey.dt_s=1e-7")], "flow.survey.duration_s"),
    ("horizon-many-steps", ["pool", *_s("sim.horizon_s=2.4e6", "sim.dt_s=1.0")],
     "integrates 1.68e+07"),  # seven closed loops of 2.4e6 steps
]

# the acoustic channel (issue 25): refused before anything runs, the field named
_AC = "comm.channel.kind=acoustic"
CHANNEL = [
    ("tdma-round-longer-than-window", ["pool", *_s(_AC, "comm.window_T_w_s=1.2", "comm.sync_s=1")],
     "comm.channel: one TDMA round takes 1.33 s, longer than comm.window_T_w_s = 1.2 s"),
    ("loss-probability-above-one",
     ["pool", *_s(_AC, "comm.channel.loss.kind=bernoulli", "comm.channel.loss.p=1.5")],
     "comm.channel.loss.p: Input should be less than or equal to 1"),
    ("range-table-not-monotone",
     ["pool", *_s(_AC, "comm.channel.loss.kind=range", "comm.channel.loss.distances_m=[10, 5]",
                  "comm.channel.loss.delivery_ratios=[0.9, 0.5]")],
     "comm.channel.loss.distances_m"),
    ("outage-after-the-horizon",
     ["pool", *_s(_AC, "comm.channel.outages=[{auv: 2, t0_s: 100, t1_s: 200}]")],
     "comm.channel.outages.0.t1_s: 200 s is after sim.horizon_s = 150 s"),
    ("outage-of-a-missing-auv",
     ["pool", *_s(_AC, "comm.channel.outages=[{auv: 7, t0_s: 10, t1_s: 20}]")],
     "comm.channel.outages.0.auv: names AUV 7, but the swarm has 4"),
    ("event-threshold-zero",
     ["pool", *_s(_AC, "comm.sync.kind=event", "comm.sync.threshold_m=0")],
     "comm.sync.threshold_m: Input should be greater than 0"),
    ("event-faster-than-a-round",
     ["pool", *_s(_AC, "comm.sync.kind=event", "comm.sync.min_interval_s=0.5")],
     "comm.sync.min_interval_s: 0.5 s is shorter than one TDMA round (1.33 s)"),
    ("event-on-the-ideal-channel", ["pool", *_s("comm.sync.kind=event")],
     "comm.sync.kind: event needs comm.channel.kind: acoustic"),
    ("knob-of-another-loss", ["pool", *_s(_AC, "comm.channel.loss.p=0.3")],
     "comm.channel.loss.p"),
]

_GEN = ("swarm.ring_offsets_m=null", "swarm.start_positions_m=null")
FORMATION = [
    ("formation-beside-hand-written-offsets",
     ["pool", *_s("swarm.formation={kind: ring, n: 4, spacing_m: 1.0}")],
     "swarm.ring_offsets_m: is given beside swarm.formation and differs"),
    ("no-formation-and-no-offsets", ["pool", *_s("swarm.ring_offsets_m=null")],
     "swarm.ring_offsets_m: is required unless swarm.formation generates it"),
    ("formation-unknown-kind",
     ["pool", *_s(*_GEN, "swarm.formation={kind: hexagon, n: 4, spacing_m: 1.0}")],
     "swarm.formation: Input tag 'hexagon'"),
    ("formation-knob-of-another-kind",
     ["pool", *_s(*_GEN, "swarm.formation={kind: ring, n: 4, spacing_m: 1.0, axis_ratio: 2}")],
     "swarm.formation.axis_ratio: unknown key"),
    ("formation-start-jitter-meets",
     ["pool", *_s(*_GEN, "swarm.formation={kind: lattice, n: 4, spacing_m: 1.0, "
                  "start: {jitter_m: 0.5}}")],
     "swarm.formation.start.jitter_m: 0.5 m is not below a quarter"),
    ("formation-start-above-surface",
     ["pool", *_s(*_GEN, "swarm.formation={kind: ring, n: 4, spacing_m: 1.0, "
                  "start: {centre_offset_m: [0, -6, 0.5]}}")],
     "swarm.formation.start.centre_offset_m: puts a start position at or above the surface"),
    ("formation-more-layers-than-auvs",
     ["pool", *_s(*_GEN, "swarm.formation={kind: ring, n: 3, spacing_m: 1.0, depth_layers: 4}")],
     "swarm.formation.depth_layers: 4 layers for 3 AUVs"),
]

# physically meaningless values, refused by a bound derived from the model
SURVEY_PLAN = [
    ("coverage-legs-beyond-the-survey",
     ["pool", *_s("flow.survey.plan=coverage", "flow.survey.coverage_legs=2")],
     "flow.survey.coverage_legs: 2 legs need"),
    ("coverage-region-above-the-goal-depth",
     ["pool", *_s("flow.survey.plan=coverage", "flow.survey.max_goal_depth_m=-3.0")],
     "flow.survey.max_goal_depth_m: -3 m is below the whole operating region"),
    ("coverage-legs-zero",
     ["pool", *_s("flow.survey.plan=coverage", "flow.survey.coverage_legs=0")],
     "flow.survey.coverage_legs: Input should be greater than or equal to 1"),
    ("uncertainty-negative-twin-prior",
     ["pool", *_s("flow.uncertainty.twin_prior.mass_fraction=-0.1")],
     "flow.uncertainty.twin_prior.mass_fraction: Input should be greater than or equal to 0"),
]


PHYSICS = [
    ("volume-cannot-hold-depth", ["pool", *_s("vehicle.plant.volume_m3=1e-6")],
     "vehicle.plant.volume_m3: 1e-06 m³ gives buoyancy B = 0.00982 N against weight W = 132.6 N"),
    ("volume-far-too-buoyant", ["pool", *_s("vehicle.plant.volume_m3=1")],
     "exceeds the heave thrust limit vehicle.thrust_limits.2 = 80 N"),
    ("absorption-overflows-exp", ["pool", *_s("energy.P_f_per_m=1e6")],
     "energy.P_f_per_m: 1e+06 1/m over the workspace's largest distance"),
]

NAMES = [
    ("name-climbs-out", ["pool", *_s("name=../../x")], "name: '../../x' is not a safe"),
    ("name-absolute", ["pool", *_s("name=/tmp/x")], "name: '/tmp/x'"),
    ("name-empty", ["pool", *_s("name=''")], "name: '' is not a safe"),
    ("name-dotdot", ["pool", *_s("name=..")], "name: '..'"),
    ("name-with-slash", ["pool", *_s("name=a/b")], "name: 'a/b'"),
    ("name-null", ["pool", *_s("name=null")], "name"),
    ("unknown-scenario", ["ocean"], "unknown scenario 'ocean'"),
    ("scenario-path-escape", ["../pool"], "unknown scenario '../pool'"),
    ("missing-yaml", ["nowhere.yaml"], "scenario file not found: nowhere.yaml"),
]

# file cases: (case id, file name, bytes of the file, text the line must contain)
FILES = [
    ("latin-1-comment", "latin.yaml",
     POOL_TEXT.replace("# Pool experiment", "# Pool exp\xe9riment", 1).encode("latin-1"),
     "latin.yaml: not UTF-8 (byte 0xe9 on line 1)"),
    ("duplicate-top-key", "dup.yaml", (POOL_TEXT + "\nseed: 7\n").encode(),
     "seed: key given twice"),
    ("duplicate-nested-key", "dupn.yaml",
     POOL_TEXT.replace("  dt_s: 0.05\n  horizon_s", "  dt_s: 0.05\n  dt_s: 0.1\n  horizon_s")
     .encode(), "sim.dt_s: key given twice"),
    ("duplicate-key-in-flow-map", "dupf.yaml",
     POOL_TEXT.replace("height_m: 0.7,", "height_m: 0.7, height_m: 0.9,").encode(),
     "obstacles.0.height_m: key given twice"),
    ("broken-yaml", "broken.yaml", (POOL_TEXT + "\nsim: [1, 2\n").encode(),
     "broken.yaml: not valid"),
    ("list-at-top", "list.yaml", b"- 1\n- 2\n", "list.yaml: top level must be a mapping"),
    ("empty-file", "empty.yaml", b"", "empty.yaml: top level must be a mapping"),
    ("tab-indented", "tab.yaml", b"name: x\nsim:\n\tdt_s: 0.1\n", "tab.yaml: not valid YAML"),
    ("missing-section", "nosw.yaml",
     POOL_TEXT.replace("\nswarm:", "\nswarm_:", 1).encode(), "swarm: missing required key"),
    ("yaml-inf-in-file", "inf.yaml",
     POOL_TEXT.replace("mass_factor: 1.0", "mass_factor: .inf", 1).encode(),
     "vehicle.twin.mass_factor"),
    ("yaml-bool-in-file", "bool.yaml",
     POOL_TEXT.replace("horizon_s: 150.0", "horizon_s: yes", 1).encode(), "sim.horizon_s"),
]

# a knob of the alternative not chosen, or under a gate that is off, is an unknown key by name
# (pool: control.policy.kind acceleration, barrier eq10 with a filtered pair input, own twin)
ALTERNATIVES = [
    ("thrust-knob-under-acceleration", ["pool", *_s("control.policy.stop_rule=table1")],
     "control.policy.stop_rule: unknown key"),
    ("thrust-check-under-acceleration", ["pool", *_s("control.policy.check.rollouts=3")],
     "control.policy.check: unknown key"),
    ("acceleration-knob-under-thrust",
     ["pool", *_s("control.policy.kind=thrust", "control.policy.exploration_mps2=0.1")],
     "control.policy.exploration_mps2: unknown key"),
    ("potential-field-knob-under-eq10", ["pool", *_s("control.barrier.gradient_cap=10")],
     "control.barrier.gradient_cap: unknown key"),
    ("eq10-knob-under-potential-field",
     ["pool", *_s("control.barrier.kind=potential_field", "control.barrier.floor_m=0.02")],
     "control.barrier.floor_m: unknown key"),
    ("barrier-knob-with-barriers-off",
     ["pool", *_s("control.barrier.kind=none", "control.barrier.tie_break=0.1")],
     "control.barrier.tie_break: unknown key"),
    ("filter-knob-on-measured-pair",
     ["pool", *_s("control.barrier.pair.kind=measured",
                  "control.barrier.pair.accel_sigma_mps2=2")],
     "control.barrier.pair.accel_sigma_mps2: unknown key"),
    ("twin-input-with-measured-own-position",
     ["pool", *_s("comm.own_position.kind=measured", "comm.own_position.twin_input=twin_policy")],
     "comm.own_position.twin_input: unknown key"),
    ("unknown-policy-kind", ["pool", *_s("control.policy.kind=torque")],
     "control.policy: Input tag 'torque'"),
    ("retired-behaviour-policy", ["pool", *_s("control.policy.behaviour_policy=initial")],
     "control.policy.behaviour_policy: the key was removed"),
    ("retired-flat-behaviour-policy", ["pool", *_s("control.thrust_behaviour_policy=initial")],
     "control.thrust_behaviour_policy: the key was removed"),
    ("flat-prefixed-key-gone", ["pool", *_s("control.thrust_stop_rule=table1")],
     "control.thrust_stop_rule: unknown key"),
]

CASES = (OVERRIDE_PATHS + TYPES_AND_FINITE + RANGES + GEOMETRY + SAMPLING_AND_CAP + SIZING + CHANNEL
         + FORMATION + SURVEY_PLAN + PHYSICS + NAMES + ALTERNATIVES)


def test_the_corpus_is_large_enough():
    assert len(CASES) + len(FILES) + len(OUT_CASES) >= 80
    ids = [c[0] for c in CASES] + [c[0] for c in FILES] + [c[0] for c in OUT_CASES]
    assert len(ids) == len(set(ids))


def _all_files(root: Path) -> set[Path]:
    return {p.relative_to(root) for p in root.rglob("*")}


def _assert_refused(result, needle: str) -> str:
    assert result.exit_code == 2, (result.exit_code, result.output, result.exception)
    assert result.stdout == ""
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("error: ")
    assert needle in lines[0], lines[0]
    assert "Traceback" not in result.stderr
    return lines[0]


def _refused_in(workdir: Path, args: list[str], needle: str, monkeypatch) -> None:
    from dtrepro.cli import app

    monkeypatch.chdir(workdir)
    before = _all_files(workdir)
    result = runner.invoke(
        app, ["estimate-flow", *args, "--out", str(workdir / "out")], env={"COLUMNS": "40"}
    )
    _assert_refused(result, needle)
    assert _all_files(workdir) == before, "a refused input wrote files"


@pytest.mark.parametrize(("case", "args", "needle"), CASES, ids=[c[0] for c in CASES])
def test_bad_option_or_override_is_one_line_exit_2(case, args, needle, tmp_path, monkeypatch):
    _refused_in(tmp_path, args, needle, monkeypatch)


@pytest.mark.parametrize(("case", "name", "data", "needle"), FILES, ids=[c[0] for c in FILES])
def test_bad_scenario_file_is_one_line_exit_2(case, name, data, needle, tmp_path, monkeypatch):
    (tmp_path / name).write_bytes(data)
    _refused_in(tmp_path, [name], needle, monkeypatch)


def test_a_directory_named_like_a_scenario_file(tmp_path, monkeypatch):
    (tmp_path / "dir.yaml").mkdir()
    _refused_in(tmp_path, ["dir.yaml"], "scenario file not found: dir.yaml", monkeypatch)


# --out cases: (case id, how to build the --out path under tmp, text the line must contain)
OUT_CASES = [
    ("out-is-a-file", lambda t: _touch(t / "taken"), "is a file, not a directory"),
    ("out-under-a-file", lambda t: _touch(t / "taken") / "sub", "cannot write"),
    ("out-in-proc", lambda t: Path("/proc/dtrepro-out"), "--out /proc/dtrepro-out: cannot write"),
    ("out-scenario-dir-is-a-file", lambda t: _touch_dir(t / "res", "pool"), "cannot write"),
]


def _touch(path: Path) -> Path:
    path.write_text("not a directory\n")
    return path


def _touch_dir(root: Path, name: str) -> Path:
    root.mkdir()
    (root / name).write_text("a file where the scenario directory goes\n")
    return root


@pytest.mark.parametrize(("case", "make_out", "needle"), OUT_CASES, ids=[c[0] for c in OUT_CASES])
def test_unusable_out_is_refused_before_computing(case, make_out, needle, tmp_path, monkeypatch):
    """--out is checked before any stage computes (the flow stage takes seconds; this < 1 s)."""
    from dtrepro import runner as stage_runner
    from dtrepro.cli import app

    def must_not_run(*args, **kwargs):
        raise AssertionError("a stage ran before --out was checked")

    monkeypatch.setattr(stage_runner, "run_stage", must_not_run)
    monkeypatch.chdir(tmp_path)
    out = make_out(tmp_path)
    before = _all_files(tmp_path)
    result = runner.invoke(app, ["estimate-flow", "pool", "--out", str(out)], env={"COLUMNS": "40"})
    line = _assert_refused(result, needle)
    assert "--out" in line
    assert _all_files(tmp_path) == before


def test_force_lets_a_large_run_past_the_size_check(tmp_path, monkeypatch):
    """--force skips only the size estimate; the stage itself is replaced here (not run)."""
    from dtrepro import runner as stage_runner
    from dtrepro.cli import app

    started = []

    def fake_stages(cfg, out, stages, **options):
        started.append((stages, cfg.flow.grid_shape))
        return {}

    monkeypatch.setattr(stage_runner, "run_stages", fake_stages)
    args = ["estimate-flow", "pool", "--out", str(tmp_path), *_s("flow.grid_shape=[1000,1000,2]")]
    refused = runner.invoke(app, args)
    _assert_refused(refused, "flow.grid_shape: 2e+06 grid points")
    assert started == []
    forced = runner.invoke(app, [*args, "--force"])
    assert forced.exit_code == 0, forced.output
    assert started == [(("flow",), [1000, 1000, 2])]


def test_user_input_error_inside_a_stage_is_exit_2_but_a_bug_is_exit_1(tmp_path, monkeypatch):
    """The boundary maps the user's errors raised deep in a stage (an infeasible eq 8 cap) to one
    line and exit 2; any other exception is a bug and keeps its traceback (exit 1)."""
    from dtrepro import runner as stage_runner
    from dtrepro.cli import app
    from dtrepro.topology import InfeasibleTopologyError

    def infeasible(*args, **kwargs):
        raise InfeasibleTopologyError("cap 1 admits no connected graph on N = 4 > 2 vehicles\nmore")

    monkeypatch.setattr(stage_runner, "run_stage", infeasible)
    user = runner.invoke(app, ["plan-topology", "pool", "--out", str(tmp_path)])
    _assert_refused(user, "cap 1 admits no connected graph")

    def bug(*args, **kwargs):
        return {}["no such key"]

    monkeypatch.setattr(stage_runner, "run_stage", bug)
    crash = runner.invoke(app, ["plan-topology", "pool", "--out", str(tmp_path)])
    assert crash.exit_code == 1
    assert isinstance(crash.exception, KeyError)


def _cli(args: list[str], cwd: Path, code: str | None = None) -> subprocess.CompletedProcess:
    env = {**os.environ, "COLUMNS": "40", "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    prog = ["-m", "dtrepro.cli"] if code is None else ["-c", code]
    return subprocess.run(
        [sys.executable, *prog, *args], cwd=cwd, env=env, capture_output=True, text=True
    )


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["estimate-flow", "pool", *_s("topology.cap=1")], "topology.cap"),
        (["run", "pool", *_s("swarm.target_m.5=1")], "swarm.target_m.5"),
        (["simulate", "pool", "--seed", "-1"], "seed"),
        (["energy", "latin.yaml"], "not UTF-8"),
        (["run", "pool", "--out", "taken"], "--out taken: is a file"),
    ],
)
def test_the_real_entry_point_refuses_the_same_way(args, needle, tmp_path):
    (tmp_path / "latin.yaml").write_bytes(b"# caf\xe9\n" + POOL_TEXT.encode())
    (tmp_path / "taken").write_text("x\n")
    before = _all_files(tmp_path)
    proc = _cli(args, tmp_path)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and needle in lines[0], proc.stderr
    assert proc.stdout == ""
    assert _all_files(tmp_path) == before


def test_a_bug_through_the_real_entry_point_shows_its_traceback(tmp_path):
    code = (
        "import sys\n"
        "import dtrepro.runner as r\n"
        "def bug(*a, **k):\n"
        "    raise ZeroDivisionError('a bug, not the user')\n"
        "r.run_stage = bug\n"
        "from dtrepro.cli import app\n"
        "sys.argv = ['dtrepro'] + sys.argv[1:]\n"
        "app()\n"
    )
    proc = _cli(["plan-topology", "pool", "--out", str(tmp_path / "o")], tmp_path, code)
    assert proc.returncode == 1
    assert "Traceback" in proc.stderr and "ZeroDivisionError: a bug, not the user" in proc.stderr


def _pool_with(*pairs: str):
    from dtrepro.config import load_scenario

    return load_scenario("pool", pairs)


def test_the_heave_bound_is_the_thrust_limit():
    """|W − B| = heave thrust limit is accepted, 0.1 % beyond it refused (eq 1: W = m g,
    B = ρ g ∇; pool: m = 13.5 kg, ρ = 1000 kg/m³, limit 80 N)."""
    from dtrepro.config import ConfigError

    m, rho, g, limit = 13.5, 1000.0, 9.82, 80.0
    edge = (m - limit / g) / rho  # sinks with exactly the limit
    assert _pool_with(f"vehicle.plant.volume_m3={edge!r}").vehicle.plant.volume_m3 == edge
    beyond = (m - 1.001 * limit / g) / rho
    with pytest.raises(ConfigError, match=r"vehicle\.plant\.volume_m3"):
        _pool_with(f"vehicle.plant.volume_m3={beyond!r}")
    stronger = _pool_with(f"vehicle.plant.volume_m3={beyond!r}", "vehicle.thrust_limits.2=81")
    assert stronger.vehicle.plant.net_heave_force_n() == pytest.approx(1.001 * limit)


def test_the_absorption_bound_keeps_exp_finite_over_the_workspace():
    """P(f̄) up to ln(float64 max) / the workspace diagonal is accepted and exp(P l) is finite
    there; beyond it refused; the Thorp variant does not read P(f̄)."""
    import math
    import sys

    import numpy as np

    from dtrepro.config import ConfigError
    from dtrepro.config.scenario import workspace_diagonal_m
    from dtrepro.energy import EnergyModel, message_energy_J
    from dtrepro.formation import desired_positions

    cfg = _pool_with()
    diagonal = workspace_diagonal_m(cfg)
    points = np.vstack([cfg.swarm.start_positions_m,
                        desired_positions(cfg.swarm.target_m, cfg.swarm.ring_offsets_m)])
    lower = points.min(axis=0) - cfg.flow.grid_margin_m
    upper = points.max(axis=0) + cfg.flow.grid_margin_m
    upper[2] = min(upper[2], 0.0)
    assert diagonal == pytest.approx(np.linalg.norm(upper - lower), rel=1e-12)
    edge = math.log(sys.float_info.max) / diagonal * (1 - 1e-12)
    ok = _pool_with(f"energy.P_f_per_m={edge!r}")
    energy = message_energy_J(1.0, diagonal, EnergyModel.from_config(ok.energy))
    assert np.isfinite(energy)
    with pytest.raises(ConfigError, match=r"energy\.P_f_per_m"):
        _pool_with(f"energy.P_f_per_m={edge * 1.01!r}")
    assert _pool_with("energy.model=thorp", "energy.P_f_per_m=1e6").energy.P_f_per_m == 1e6
