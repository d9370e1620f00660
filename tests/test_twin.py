"""Matching (eq 18-20) on a single vehicle: a known parameter perturbation is recovered."""

from dataclasses import replace

import numpy as np
import pytest

from dtrepro.config import MatchingConfig, SensorConfig
from dtrepro.dynamics import THETA_INDEX, bluerov2_heavy, rk4_step, stack_theta
from dtrepro.flow import RBFField
from dtrepro.simulate import SensorNoise, _measure
from dtrepro.twin import DAMPING, DigitalTwin, MatchingSettings, apply_phi, match_parameters

ALPHA = np.array(
    [[0.6, -1.0, 1.0, -1.5, 2.0], [-0.4, 2.0, 3.0, 0.0, 2.5], [0.3, 0.0, 5.0, -1.0, 2.2]]
)


def _settings(**changes) -> MatchingSettings:
    """The config's matching settings with ``changes``."""
    return replace(MatchingSettings.from_config(MatchingConfig()), **changes)


def _record(theta_true, x0, taus, field):
    fn = lambda p, t: field.velocity_and_jacobian(p, t)  # noqa: E731
    xs = [x0]
    x = x0
    for tau in taus:
        x = rk4_step(x, tau, 0.05, theta_true, fn, surface=True)
        xs.append(x)
    return np.stack(xs)


def _case(mass_factor, drag_factor, start_depth=-0.8):
    prior = stack_theta([bluerov2_heavy().with_neutral_buoyancy()])
    truth = prior.copy()
    truth[0, THETA_INDEX["mass_kg"]] *= mass_factor
    truth[0, DAMPING] *= drag_factor
    x0 = np.array([[1.0, 3.0, start_depth, np.pi / 2, 0.2, 0.0, 0.0, 0.0]])
    k = np.arange(20)
    taus = np.stack(
        [np.array([[10.0 + 5 * np.sin(0.4 * i), 2.0, -3.0 + np.cos(0.3 * i), 0.0]]) for i in k]
    )
    return prior, truth, x0, taus


@pytest.mark.parametrize("mass_factor,drag_factor", [(0.7, 1.0), (1.0, 1.15), (0.85, 0.9)])
def test_noise_free_recovers_mass_and_drag(mass_factor, drag_factor):
    field = RBFField(ALPHA)
    prior, truth, x0, taus = _case(mass_factor, drag_factor)
    xs = _record(truth, x0, taus, field)
    phi0 = np.array([[prior[0, 0], 1.0]])
    step = match_parameters(
        xs[0],
        taus,
        xs[1:, :, :3],
        0.05,
        prior,
        phi0,
        ALPHA,
        _settings(prior_weight_Q=(1e-9, 1e-9), rel_tol=1e-10, max_iterations=40),
    )
    assert step.converged.all()
    np.testing.assert_allclose(step.phi[0], [truth[0, 0], drag_factor], rtol=1e-5)
    np.testing.assert_allclose(apply_phi(prior, step.phi), truth, rtol=1e-5)


def test_noisy_mass_drop_recovered_within_ten_percent():
    """Several windows of noisy data (2 cm / 1 cm / 0.5°): the 30 % mass drop is found."""
    field = RBFField(ALPHA)
    prior, truth, x0, taus = _case(0.7, 1.0)
    rng = np.random.default_rng(3)
    noise = SensorNoise.from_config(SensorConfig())
    estimates = []
    for _ in range(5):
        xs = _record(truth, x0, taus, field)
        meas = np.stack([_measure(x, noise, rng) for x in xs])
        phi0 = np.array([[prior[0, 0], 1.0]])
        step = match_parameters(
            meas[0],
            taus,
            meas[1:, :, :3],
            0.05,
            prior,
            phi0,
            ALPHA,
            _settings(),
        )
        estimates.append(step.phi[0, 0])
    err = abs(np.mean(estimates) - truth[0, 0]) / truth[0, 0]
    assert err < 0.1
    assert abs(np.mean(estimates) - prior[0, 0]) > 3.0  # moved most of the 4 kg


def test_surfaced_vehicle_mass_from_its_floating_depth():
    """At the surface the replay's own surface model explains the floating depth."""
    field = RBFField(ALPHA)
    prior = stack_theta([bluerov2_heavy().with_neutral_buoyancy()])
    truth = prior.copy()
    truth[0, 0] *= 0.7
    x = np.array([[1.0, 3.0, -0.2, np.pi / 2, 0, 0, 0, 0]])
    tau = np.array([[0.0, 0.0, -5.0, 0.0]])
    fn = lambda p, t: field.velocity_and_jacobian(p, t)  # noqa: E731
    for _ in range(400):
        x = rk4_step(x, tau, 0.05, truth, fn, surface=True)
    assert x[0, 2] > -0.1  # floating
    taus = np.repeat(tau[None], 20, axis=0)
    xs = _record(truth, x, taus, field)
    step = match_parameters(
        xs[0],
        taus,
        xs[1:, :, :3],
        0.05,
        prior,
        np.array([[13.5, 1.0]]),
        ALPHA,
        _settings(prior_weight_Q=(1e-9, 1e2)),
    )
    assert step.phi[0, 0] == pytest.approx(truth[0, 0], rel=0.02)


def test_settings_come_from_the_config():
    cfg = MatchingConfig(prior_weight_Q_drag=0.5, forgetting=0.9)
    settings = MatchingSettings.from_config(cfg)
    assert settings.prior_weight_Q == (cfg.prior_weight_Q_mass, 0.5)
    assert settings.forgetting == 0.9
    assert settings.max_iterations == cfg.max_iterations


def _twin(prior, x0, gain=0.3):
    return DigitalTwin(prior, x0, ALPHA, _settings(), 0.05, gain, measurement_sigma_m=0.02)


def _sync_part(twin, xs, taus):
    """One sync part of noise-free data: the AUV's measured states and applied thrust."""
    for k in range(taus.shape[0] + 1):
        twin.step(twin.state, measured=xs[k], applied_thrust=taus[min(k, taus.shape[0] - 1)])
    return twin.end_sync_part(matching=True)


def test_digital_twin_detects_and_matches_a_mass_change():
    """Sync parts of the prior vehicle, then of one 30 % lighter: the twin keeps its mass and
    gathers information, flags the change in the first changed window and follows it."""
    field = RBFField(ALPHA)
    prior, truth, x0, taus = _case(0.7, 1.0)
    twin = _twin(prior, x0)
    q_start = twin.information.copy()
    same = _record(prior, x0, taus, field)
    before = [_sync_part(twin, same, taus) for _ in range(3)]
    assert not any(r.change_detected.any() for r in before)
    assert before[-1].mass_kg[0] == pytest.approx(prior[0, 0], rel=1e-3)
    assert twin.information[0, 0, 0] > 100 * q_start[0, 0, 0]
    lighter = _record(truth, x0, taus, field)
    after = [_sync_part(twin, lighter, taus) for _ in range(3)]
    assert after[0].change_detected.all()
    assert (after[0].iterations > 0).all()
    assert twin.theta[0, THETA_INDEX["mass_kg"]] == pytest.approx(truth[0, 0], rel=2e-2)
    assert after[-1].mass_kg[0] == twin.theta[0, THETA_INDEX["mass_kg"]]


def test_digital_twin_sync_is_the_filtered_correction():
    prior = stack_theta([bluerov2_heavy().with_neutral_buoyancy()] * 2)
    x0 = np.zeros((2, 8))
    twin = _twin(prior, x0, gain=0.25)
    measured = np.zeros((2, 8))
    measured[:, 0] = [0.4, -0.8]
    measured[:, 3] = [np.pi - 0.1, 0.0]  # the yaw error is wrapped
    own = np.zeros((2, 8))
    own[:, 3] = [-np.pi + 0.1, 0.0]
    twin.step(twin.state, measured=measured, applied_thrust=np.zeros((2, 4)))
    twin.sync(measured[None], own[None])
    np.testing.assert_allclose(twin.state[:, 0], [0.1, -0.2])
    np.testing.assert_allclose(twin.state[:, 3], [-0.05, 0.0], atol=1e-12)
    report = twin.end_sync_part(matching=False)  # one sample: no matching, Ξ^DT unchanged
    assert (report.iterations == 0).all()
    np.testing.assert_array_equal(twin.theta, prior)


def _onboard(mode, start, sync_gain=1.0):
    from dtrepro.twin import onboard_twins

    return onboard_twins(mode, start, ALPHA, 0.05, sync_gain)


def test_onboard_twin_integrates_the_applied_thrust_in_the_twin_model():
    """``applied_thrust``: eq (1) with Ξ^DT, the estimated flow and the thrust the AUV applied
    (the numpy RK4 step of the same model gives the same state)."""
    prior, _, x0, taus = _case(1.0, 1.0)
    field = RBFField(ALPHA)
    onboard = _onboard("applied_thrust", x0)
    for k in range(5):
        onboard.step(prior, x0, taus[k], in_sync=False)
    expected = _record(prior, x0[0], taus[:5, 0], field)[-1]
    np.testing.assert_allclose(onboard.state[0], expected, rtol=0, atol=1e-10)
    virtual = np.zeros((1, 8))
    np.testing.assert_array_equal(onboard.position(virtual), onboard.state[:, :3])


def test_onboard_twin_dead_reckons_the_measured_velocity():
    """``measured_velocity``: p̂ advances by J(ψ) ν of the AUV's own measurement (no model)."""
    x0 = np.array([[1.0, 3.0, -0.8, np.pi / 2, 0.0, 0.0, 0.0, 0.0]])
    onboard = _onboard("measured_velocity", x0)
    meas = x0.copy()
    meas[0, 3:] = [np.pi / 2, 0.2, 0.1, -0.05, 0.0]  # heading +y: surge along y, sway along -x
    for _ in range(10):
        onboard.step(None, meas, np.zeros((1, 4)), in_sync=False)
    np.testing.assert_allclose(onboard.state[0, :3], [1.0 - 0.05, 3.0 + 0.1, -0.8 - 0.025])
    np.testing.assert_array_equal(onboard.state[0, 3:], meas[0, 3:])


def test_onboard_twin_sync_correction_and_the_virtual_twin_reading():
    """At the end of a sync part the copy takes gain × the mean error recorded over the part;
    ``twin_policy`` is the virtual twin itself."""
    x0 = np.zeros((1, 8))
    onboard = _onboard("measured_velocity", x0, sync_gain=0.5)
    meas = x0.copy()
    meas[0, :3] = [0.1, -0.2, 0.04]
    for _ in range(3):
        onboard.step(None, meas, np.zeros((1, 4)), in_sync=True)
    onboard.end_sync_part()
    np.testing.assert_allclose(onboard.state[0, :3], [0.05, -0.1, 0.02])
    virtual = np.array([[0.3, 0.2, -0.1, 0, 0, 0, 0, 0]])
    policy = _onboard("twin_policy", x0)
    policy.step(None, meas, np.zeros((1, 4)), in_sync=True)
    policy.end_sync_part()
    np.testing.assert_array_equal(policy.position(virtual), virtual[:, :3])
    with pytest.raises(ValueError, match="own twin input"):
        _onboard("teleport", x0)


def test_every_own_twin_input_has_an_own_position_class():
    """One :class:`~dtrepro.twin.OwnPosition` class per ``comm.own_position.twin_input`` value of
    the config schema, each with the protocol's methods."""
    import typing

    from dtrepro.config.swarm import TwinOwnPosition
    from dtrepro.twin import OWN_POSITIONS

    values = typing.get_args(TwinOwnPosition.model_fields["twin_input"].annotation)
    assert set(OWN_POSITIONS) == set(values)
    for cls in OWN_POSITIONS.values():
        assert all(callable(getattr(cls, m, None)) for m in ("position", "step", "end_sync_part"))
