"""Config: strict schema, one-line errors naming the field, overrides, hashing."""

import math

import pytest
import yaml

from dtrepro.config import (
    ConfigError,
    apply_overrides,
    config_hash,
    load_scenario,
    scenario_path,
    validate_scenario,
)


def pool_dict():
    return yaml.safe_load(scenario_path("pool").read_text())


@pytest.mark.parametrize("name", ["pool", "lake", "sea"])
def test_builtin_scenarios_load(name):
    cfg = load_scenario(name)
    assert cfg.name == name
    assert cfg.swarm.n_auv == 4
    assert cfg.flow.estimator.windows_M == 6  # Table 1
    assert cfg.control.alpha_bar == 0.5 and cfg.control.k_ij == 0.4 and cfg.control.k_o == 0.6
    assert cfg.safety.safe_distance_rho_m == 0.25 and cfg.safety.min_separation_R_m == 0.2
    assert cfg.comm.window_T_w_s == 5.0
    assert cfg.energy.P_f_per_m == 0.035 and cfg.energy.H_m == 0.15
    assert math.isclose(cfg.energy.C, 4.2 * 10 ** (-9.5), rel_tol=1e-12)
    assert any(t.metric == "flow.e_c_mean_mps" for t in cfg.thresholds)


def test_paper_numbers_pool():
    cfg = load_scenario("pool")
    assert cfg.flow.adcp_position_m == [1.0, 4.6, -0.2]
    assert cfg.flow.adcp_velocity_mps == pytest.approx([-0.017, 0.052, -0.038])
    assert cfg.swarm.target_m == [-0.9, 5.9, -0.1]
    assert [o.height_m for o in cfg.obstacles] == [0.7, 1.4]


def _error(data) -> str:
    with pytest.raises(ConfigError) as err:
        validate_scenario(data)
    msg = str(err.value)
    assert "\n" not in msg
    return msg


def test_unknown_key_is_named():
    d = pool_dict()
    d["flow"]["estimatr"] = {}
    assert _error(d).startswith("flow.estimatr: unknown key")


def test_missing_key_is_named():
    d = pool_dict()
    del d["swarm"]["target_m"]
    assert _error(d).startswith("swarm.target_m: missing")


def test_wrong_type_and_nonpositive_mass_and_nan():
    d = pool_dict()
    d["sim"]["dt_s"] = "fast"
    assert _error(d).startswith("sim.dt_s")
    d = pool_dict()
    d["vehicle"]["plant"]["mass_kg"] = -1.0
    assert _error(d).startswith("vehicle.plant.mass_kg")
    d = pool_dict()
    d["obstacles"][0]["radius_m"] = float("nan")
    assert _error(d).startswith("obstacles.0.radius_m")
    d = pool_dict()
    d["flow"]["neuron_widths_m"][0] = 0.0
    assert _error(d).startswith("flow.neuron_widths_m.0")


def test_offsets_must_close():
    d = pool_dict()
    d["swarm"]["ring_offsets_m"][0] = [1.9, 0.0, 0.0]
    msg = _error(d)
    assert msg.startswith("swarm.ring_offsets_m") and "do not close" in msg


def test_obstacle_enclosing_start():
    d = pool_dict()
    d["swarm"]["start_positions_m"][0] = [1.5, 4.0, -0.5]
    msg = _error(d)
    assert msg.startswith("obstacles.0: lies within safety.safe_distance_rho_m")
    assert "swarm.start_positions_m.0" in msg


def test_unknown_scenario():
    with pytest.raises(ConfigError, match="unknown scenario 'ocean'"):
        load_scenario("ocean")


def test_overrides_and_hash():
    a = load_scenario("pool")
    b = load_scenario("pool", ["sim.horizon_s=60", "swarm.target_m.2=-0.2"])
    assert b.sim.horizon_s == 60.0 and b.swarm.target_m[2] == -0.2
    assert config_hash(a) != config_hash(b)
    assert config_hash(a) == config_hash(load_scenario("pool"))
    with pytest.raises(ConfigError, match="expected key.path=value"):
        load_scenario("pool", ["sim.horizon_s"])
    with pytest.raises(ConfigError, match="sim.horizon_s"):
        load_scenario("pool", ["sim.horizon_s=-5"])
    d = pool_dict()
    moves = ["obstacles.1.base_centre_m=[1, 2, -1]", "vehicle.plant.volume_m3=0.02"]
    moved = apply_overrides(d, moves)
    assert moved["obstacles"][1]["base_centre_m"] == [1, 2, -1] and d == pool_dict()
    assert moved["vehicle"]["plant"] == {"volume_m3": 0.02}


def test_seed_override():
    assert load_scenario("pool", seed=7).seed == 7


def test_sections_are_frozen():
    from pydantic import ValidationError

    cfg = load_scenario("pool")
    with pytest.raises(ValidationError, match="frozen"):
        cfg.sim.horizon_s = 60.0
    with pytest.raises(ValidationError, match="frozen"):
        cfg.seed = 1
    changed = cfg.model_copy(update={"sim": cfg.sim.model_copy(update={"horizon_s": 60.0})})
    assert changed.sim.horizon_s == 60.0 and cfg.sim.horizon_s == 150.0


@pytest.mark.parametrize("name", ["pool", "lake", "sea"])
def test_desired_positions_match_the_formation_module(name):
    import numpy as np

    from dtrepro.formation import desired_positions

    swarm = load_scenario(name).swarm
    expected = desired_positions(swarm.target_m, swarm.ring_offsets_m)
    assert np.allclose(swarm.desired_positions_m(), expected, rtol=0, atol=1e-12)


def test_yaml_1_2_exponents_are_numbers_and_keys_are_unique():
    cfg = load_scenario("pool", ["sim.dt_s=5e-2", "flow.estimator.rel_tol=1e-9"])
    assert cfg.sim.dt_s == 0.05 and cfg.flow.estimator.rel_tol == 1e-9
    with pytest.raises(ConfigError, match=r"^matching\.mu: key given twice"):
        load_scenario("pool", ["matching={mu: 1.0, mu: 2.0}"])


def test_run_size_of_the_pool():
    from dtrepro.sizing import MAX_ARRAY_BYTES, check_run_size

    size = check_run_size(load_scenario("pool"))
    steps = {p.name: p.steps for p in size.parts}
    assert steps["closed loop"] == 7 * 3000  # seven variants of 150 s / 0.05 s
    # auv, twin (dt), the same under the paper's readings (dt-literal), nominal (no-dt)
    assert steps["survey"] == 1200 and steps["IRL rollouts"] == 5 * 400
    assert size.grid_points == 17 * 19 * 5
    assert size.largest.name == "closed loop" and size.largest.array_bytes < MAX_ARRAY_BYTES / 500
    big = load_scenario("pool", ["sim.dt_s=1e-6"])
    with pytest.raises(ConfigError, match=r"^sim\.horizon_s / sim\.dt_s: the closed loop needs"):
        check_run_size(big)
    assert check_run_size(big, force=True).largest.array_bytes > 100 * 2**30


def test_a_retired_value_is_refused_by_name_with_where_its_numbers_are():
    from dtrepro.config import ConfigError, Retired, refuse_retired

    registry = (
        Retired("control.old_switch", "replay", "see docs/benchmarks.md, 'old switch'"),
        Retired("flow.gone_key", None, "see docs/benchmarks.md, 'gone key'"),
    )
    refuse_retired({"control": {"old_switch": "kept"}}, registry)  # another value passes
    with pytest.raises(ConfigError, match=r"^control\.old_switch: the value 'replay' was removed; "
                                          r"see docs/benchmarks\.md, 'old switch'$"):
        refuse_retired({"control": {"old_switch": "replay"}}, registry)
    with pytest.raises(ConfigError, match=r"^flow\.gone_key: the key was removed"):
        refuse_retired({"flow": {"gone_key": 3}}, registry)


def test_set_walks_a_kind_union_by_the_data_s_kind():
    """``--set a.loss.p=...`` reaches the member the data's ``kind`` selects (or the one that has
    the key); an unknown kind or a key no member has is one line naming the field."""
    from dtrepro.config import ConfigError
    from dtrepro.config.channel import AcousticChannel
    from dtrepro.config.loading import _child_type

    members = _child_type(AcousticChannel, "loss", "comm.channel.loss", "--set")
    assert isinstance(members, tuple) and len(members) == 4
    p_type = _child_type(members, "p", "comm.channel.loss.p", "--set", {"kind": "bernoulli"})
    assert p_type is float
    assert _child_type(members, "p", "comm.channel.loss.p", "--set", {}) is float  # only bernoulli
    with pytest.raises(ConfigError, match=r"^comm\.channel\.loss\.kind: unknown kind 'fog'"):
        _child_type(members, "p", "comm.channel.loss.p", "--set", {"kind": "fog"})
    with pytest.raises(ConfigError, match=r"^comm\.channel\.loss\.q: unknown key"):
        _child_type(members, "q", "comm.channel.loss.q", "--set", {})


# --------------------------------------------------------------------------- kind sections
def test_a_knob_of_the_other_alternative_in_a_file_is_one_line_naming_it():
    """Validation (a YAML mapping, not ``--set``) names the key as written, without the tag."""
    from dtrepro.config import read_scenario_file, scenario_path, validate_scenario

    cases = {
        "control.policy.stop_rule": {"policy": {"kind": "acceleration", "stop_rule": "table1"}},
        "control.policy.exploration_mps2": {"policy": {"exploration_mps2": 0.1}},  # thrust default
        "control.barrier.gain": {"barrier": {"gain": 1e-3}},  # eq10 default
        "control.barrier.pair": {"barrier": {"kind": "none", "pair": {"kind": "filtered"}}},
    }
    for field, control in cases.items():
        data = read_scenario_file(scenario_path("pool"))
        data["control"] = control
        with pytest.raises(ConfigError) as err:
            validate_scenario(data)
        line = str(err.value)
        assert line.startswith(f"{field}: unknown key") and "\n" not in line, line


def test_setting_a_kind_replaces_the_section_with_the_new_alternative():
    lake = load_scenario("lake")  # thrust, the default alternative
    assert lake.control.policy.kind == "thrust"
    tuned = load_scenario("lake", overrides=["control.policy.rollouts=12",
                                             "control.policy.stop_rule=table1_and_relative"])
    assert (tuned.control.policy.rollouts, tuned.control.policy.stop_rule) == (
        12, "table1_and_relative")
    moved = load_scenario("lake", overrides=["control.policy.rollouts=12",
                                             "control.policy.stop_rule=table1_and_relative",
                                             "control.policy.kind=acceleration"])
    default_acceleration = load_scenario("pool").control.policy
    assert moved.control.policy == default_acceleration  # the thrust knobs did not come along
    # the same kind keeps the section; a knob after the kind belongs to the new alternative
    kept = load_scenario("lake", overrides=["control.policy.rollouts=12",
                                            "control.policy.kind=thrust"])
    assert kept.control.policy.rollouts == 12
    after = load_scenario("lake", overrides=["control.policy.kind=acceleration",
                                             "control.policy.rollouts=3"])
    assert (after.control.policy.kind, after.control.policy.rollouts) == ("acceleration", 3)
    off = load_scenario("lake", overrides=["control.barrier.kind=none"])
    assert off.control.barrier.model_dump() == {"kind": "none"}
    back = load_scenario("lake", overrides=["control.barrier.kind=none",
                                            "control.barrier.kind=potential_field"])
    assert back.control.barrier.kind == "potential_field" and back.control.barrier.gain == 1e-3


def test_at_paper_reading_replaces_a_changed_kind_with_the_paper_alternative():
    from dtrepro.config import validate_scenario
    from dtrepro.readings import CONTROLLER_SECTIONS, at_paper_reading, departures

    cfg = load_scenario("pool", overrides=["control.barrier.kind=none",
                                           "comm.own_position.kind=measured"])
    dump = cfg.model_dump(mode="json")
    assert dump["control"]["policy"]["kind"] == "acceleration"
    assert "pair" not in dump["control"]["barrier"]
    paper = at_paper_reading(dump, CONTROLLER_SECTIONS)
    assert paper["control"]["policy"] == {"kind": "thrust", "table1_norm": "function_rms",
                                          "stop_rule": "table1"}
    assert paper["control"]["barrier"] == {"kind": "eq10", "pair": {"kind": "filtered"}}
    assert paper["comm"]["own_position"] == {"kind": "twin", "twin_input": "twin_policy"}
    literal = validate_scenario(paper)
    assert not [p for p in departures(literal.model_dump(mode="json"))
                if p.split(".")[0] in CONTROLLER_SECTIONS]
    # the paper alternatives at their schema defaults, the scenario's other knobs kept
    assert literal.control.policy.rollouts == 30 and literal.control.barrier.floor_m == 0.01
    assert literal.control.irl == cfg.control.irl and literal.control.k_o == cfg.control.k_o
