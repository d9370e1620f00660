"""Typed, strict scenario configuration.

One pydantic schema for every scenario (pool, lake, sea, or a user's YAML). Every model forbids
unknown keys, every physical field carries its unit in its name, and a bad value raises
:class:`ConfigError` with a one-line message naming the field. This module imports no numerical
or domain code.

Sections
--------
``flow`` (eq 2-7), ``swarm`` (formation, target, starts), ``vehicle`` (eq 1 parameters of the
plant and of the twin), ``sensors``, ``obstacles``, ``safety`` (Table 1 ρ, R#), ``topology``
(eq 8), ``comm`` (eq 9), ``control`` (eq 10-17), ``matching`` (eq 18-20), ``change`` (the
changing-environment experiment), ``energy`` (E_total), ``sim`` and ``thresholds``.

Modules
-------
``_base`` (the strict model, error types, number types), ``flow``, ``swarm`` (swarm, vehicle,
sensors, obstacles, safety, topology, comm, energy), ``control`` (control, matching),
``scenario`` (change, sim, thresholds, the ``Scenario`` and its cross-section rules),
``retired`` (removed values, refused by name) and ``loading`` (YAML, ``--set``, validation,
canonical JSON and hash). Import names from ``dtrepro.config``; the split into modules is not
part of the interface.
"""

from dtrepro.config._base import (
    BUILTIN_SCENARIOS,
    MAX_OBSTACLE_RADIUS_M,
    SAFE_NAME,
    SAME_POINT_M,
    SCENARIO_DIR,
    Bounds,
    ConfigError,
    FieldRuleError,
    FiniteFloat,
    NonNegFloat,
    NonNegVec4,
    PositiveFloat,
    PositiveVec4,
    Strict,
    Vec3,
)
from dtrepro.config.channel import (
    AcousticChannel,
    BernoulliLoss,
    ChannelConfig,
    EventSync,
    GilbertElliottLoss,
    IdealChannel,
    LossConfig,
    NoLoss,
    Outage,
    PeriodicSync,
    RangeLoss,
    SyncConfig,
)
from dtrepro.config.control import ControlConfig, MatchingConfig
from dtrepro.config.flow import (
    EstimatorConfig,
    EstimatorFamilyConfig,
    FlowConfig,
    RandomOceanConfig,
    SurveyConfig,
    TidalTruth,
    TwinPriorSigma,
    UncertaintyConfig,
    VortexTruth,
)
from dtrepro.config.loading import (
    apply_overrides,
    canonical_json,
    config_hash,
    load_scenario,
    read_scenario_file,
    scenario_path,
    validate_scenario,
)
from dtrepro.config.retired import RETIRED, Retired, refuse_retired
from dtrepro.config.scenario import ChangeConfig, Scenario, SimConfig, Threshold
from dtrepro.config.swarm import (
    CommConfig,
    EnergyConfig,
    ObstacleConfig,
    SafetyConfig,
    SensorConfig,
    SwarmConfig,
    TopologyConfig,
    TwinErrorConfig,
    VehicleConfig,
    VehicleParamsConfig,
)

__all__ = [
    "AcousticChannel", "BernoulliLoss", "ChannelConfig", "EventSync", "GilbertElliottLoss",
    "IdealChannel", "LossConfig", "NoLoss", "Outage", "PeriodicSync", "RangeLoss", "SyncConfig",
    "BUILTIN_SCENARIOS", "Bounds", "ChangeConfig", "CommConfig", "ConfigError", "ControlConfig",
    "EnergyConfig", "EstimatorConfig", "EstimatorFamilyConfig", "FieldRuleError", "FiniteFloat",
    "FlowConfig", "MAX_OBSTACLE_RADIUS_M", "MatchingConfig", "NonNegFloat", "NonNegVec4",
    "ObstacleConfig", "PositiveFloat", "PositiveVec4", "RETIRED", "RandomOceanConfig",
    "Retired", "SAFE_NAME", "SAME_POINT_M", "SCENARIO_DIR", "SafetyConfig", "Scenario",
    "SensorConfig", "SimConfig", "Strict", "SurveyConfig", "SwarmConfig", "Threshold",
    "TidalTruth", "TopologyConfig", "TwinErrorConfig", "TwinPriorSigma", "UncertaintyConfig",
    "Vec3", "VehicleConfig",
    "VehicleParamsConfig", "VortexTruth", "apply_overrides", "canonical_json", "config_hash",
    "load_scenario", "read_scenario_file", "refuse_retired", "scenario_path",
    "validate_scenario",
]
