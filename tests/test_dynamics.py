"""Tests of eq (1), the 4-DOF AUV model (dtrepro.dynamics)."""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest

from dtrepro import dynamics as dyn
from dtrepro import flow
from dtrepro.backend import NUMPY

RNG_SEED = 20240611


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(RNG_SEED)


def random_states(rng: np.random.Generator, n: int, depth=(-3.0, -0.5)) -> np.ndarray:
    x = np.empty((n, 8))
    x[:, 0:2] = rng.uniform(-3, 3, (n, 2))
    x[:, 2] = rng.uniform(*depth, n)
    x[:, 3] = rng.uniform(-np.pi, np.pi, n)
    x[:, 4:7] = rng.uniform(-0.6, 0.6, (n, 3))
    x[:, 7] = rng.uniform(-0.8, 0.8, n)
    return x


def random_theta(rng: np.random.Generator, n: int) -> np.ndarray:
    base = dyn.bluerov2_heavy().to_vector()
    scale = rng.uniform(0.8, 1.2, (n, dyn.N_THETA))
    theta = base * scale
    # give sway and yaw some linear damping so every parameter has a non-zero effect
    theta[:, dyn.THETA_INDEX["linear_damping_v"]] = rng.uniform(1, 10, n)
    theta[:, dyn.THETA_INDEX["linear_damping_r"]] = rng.uniform(0.1, 1, n)
    return theta


def casadi_eval(f: ca.Function, *args) -> np.ndarray:
    return np.asarray(f(*args)).ravel()


# --------------------------------------------------------------------------- parameters
def test_bluerov2_heavy_published_values():
    p = dyn.bluerov2_heavy()
    assert p.weight_n == pytest.approx(132.570, abs=1e-9)
    assert p.buoyancy_n == pytest.approx(131.588, abs=1e-9)
    assert p.weight_n - p.buoyancy_n == pytest.approx(0.982, abs=1e-9)
    np.testing.assert_allclose(p.inertia_diagonal, [19.86, 20.62, 32.18, 0.592], atol=1e-12)
    neutral = p.with_neutral_buoyancy()
    assert neutral.weight_n == pytest.approx(neutral.buoyancy_n, rel=1e-14)
    assert neutral.mass_kg == p.mass_kg


def test_theta_round_trip_and_names():
    p = dyn.bluerov2_heavy()
    theta = p.to_vector()
    assert theta.shape == (dyn.N_THETA,) == (len(dyn.THETA_NAMES),)
    assert dyn.VehicleParams.from_vector(theta) == p
    assert theta[dyn.THETA_INDEX["added_mass_w"]] == 18.68
    assert theta[dyn.THETA_INDEX["quadratic_damping_v"]] == 217.0
    stacked = dyn.stack_theta([p, p.with_neutral_buoyancy()])
    assert stacked.shape == (2, dyn.N_THETA)
    with pytest.raises(ValueError):
        dataclasses.replace(p, mass_kg=-1.0)
    with pytest.raises(ValueError):
        dyn.VehicleParams.from_vector(theta[:-1])


# --------------------------------------------------------------------------- one builder
@pytest.mark.parametrize("surface", [False, True])
def test_numpy_and_casadi_agree(rng, surface):
    n = 50
    # for the surface case put some vehicles in the breaching band and above the water
    x = random_states(rng, n, depth=(-0.4, 0.3) if surface else (-3.0, -0.5))
    tau = rng.uniform(-40, 40, (n, 4))
    vc = rng.uniform(-0.1, 0.1, (n, 3))
    G = rng.uniform(-0.05, 0.05, (n, 3, 3))
    theta = random_theta(rng, n)
    xdot = dyn.rhs(x, tau, vc, G, theta, surface=surface)
    f = dyn.casadi_rhs(surface=surface)
    for k in range(n):
        ref = casadi_eval(f, x[k], tau[k], vc[k], G[k], theta[k])
        np.testing.assert_allclose(xdot[k], ref, rtol=0, atol=1e-12)


def test_kinematics_are_eta_dot_equals_J_nu(rng):
    x = random_states(rng, 10)
    xdot = dyn.rhs(x, np.zeros((10, 4)), None, None, dyn.bluerov2_heavy().to_vector())
    c, s = np.cos(x[:, 3]), np.sin(x[:, 3])
    np.testing.assert_allclose(xdot[:, 0], c * x[:, 4] - s * x[:, 5], atol=1e-15)
    np.testing.assert_allclose(xdot[:, 1], s * x[:, 4] + c * x[:, 5], atol=1e-15)
    np.testing.assert_allclose(xdot[:, 2], x[:, 6], atol=1e-15)
    np.testing.assert_allclose(xdot[:, 3], x[:, 7], atol=1e-15)


def test_casadi_jacobians_match_finite_differences(rng):
    f = dyn.casadi_rhs(surface=False)
    xs, taus, vcs, gs, ths = (ca.SX.sym(n, *s) for n, s in
                              [("x", (8, 1)), ("t", (4, 1)), ("v", (3, 1)), ("g", (3, 3)),
                               ("th", (dyn.N_THETA, 1))])
    out = f(xs, taus, vcs, gs, ths)
    jac = ca.Function("j", [xs, taus, vcs, gs, ths],
                      [ca.jacobian(out, xs), ca.jacobian(out, taus), ca.jacobian(out, ths)])
    for _ in range(5):
        x = random_states(rng, 1)[0]
        tau = rng.uniform(-30, 30, 4)
        vc = rng.uniform(-0.1, 0.1, 3)
        G = rng.uniform(-0.05, 0.05, (3, 3))
        th = random_theta(rng, 1)[0]
        jx, jt, jth = (np.asarray(j) for j in jac(x, tau, vc, G, th))
        for arg_index, j_ad in ((0, jx), (1, jt), (2, jth)):
            args = [x, tau, th]
            base = args[arg_index]
            j_fd = np.empty((8, base.size))
            for k in range(base.size):
                h = 1e-6 * max(1.0, abs(base[k]))
                plus, minus = base.copy(), base.copy()
                plus[k] += h
                minus[k] -= h
                a_plus, a_minus = list(args), list(args)
                a_plus[arg_index], a_minus[arg_index] = plus, minus
                f_plus = dyn.rhs(a_plus[0], a_plus[1], vc, G, a_plus[2])
                f_minus = dyn.rhs(a_minus[0], a_minus[1], vc, G, a_minus[2])
                j_fd[:, k] = (f_plus - f_minus) / (2 * h)
            np.testing.assert_allclose(j_ad, j_fd, rtol=1e-6, atol=1e-7)


# --------------------------------------------------------------------------- physics
def body_current_rate_uniform(x: np.ndarray, vc: np.ndarray) -> np.ndarray:
    """ν̇_c = −S(r) ν_c for a uniform, constant inertial current (the vehicle only turns)."""
    c, s = np.cos(x[:, 3]), np.sin(x[:, 3])
    uc = c * vc[:, 0] + s * vc[:, 1]
    vcb = -s * vc[:, 0] + c * vc[:, 1]
    r = x[:, 7]
    return np.stack([r * vcb, -r * uc, np.zeros_like(r)], axis=1)


def test_galilean_invariance_uniform_current(rng):
    """Equal relative velocities in different uniform currents give equal ν̇_r (also with r ≠ 0)."""
    n = 20
    theta = random_theta(rng, n)
    tau = rng.uniform(-30, 30, (n, 4))
    nu_r = rng.uniform(-0.5, 0.5, (n, 3))
    r = rng.uniform(-0.8, 0.8, n)
    nu_dot_r = []
    for _ in range(3):
        vc = rng.uniform(-0.3, 0.3, (n, 3))
        x = random_states(rng, n)
        x[:, 7] = r
        c, s = np.cos(x[:, 3]), np.sin(x[:, 3])
        nu_c = np.stack([c * vc[:, 0] + s * vc[:, 1], -s * vc[:, 0] + c * vc[:, 1], vc[:, 2]], 1)
        x[:, 4:7] = nu_r + nu_c
        xdot = dyn.rhs(x, tau, vc, np.zeros((n, 3, 3)), theta)
        nu_dot_r.append(xdot[:, 4:7] - body_current_rate_uniform(x, vc))
        # yaw acceleration depends on ν_r only as well
        nu_dot_r[-1] = np.concatenate([nu_dot_r[-1], xdot[:, 7:8]], axis=1)
    assert np.max(np.abs(r)) > 0.1
    np.testing.assert_allclose(nu_dot_r[1], nu_dot_r[0], atol=1e-12)
    np.testing.assert_allclose(nu_dot_r[2], nu_dot_r[0], atol=1e-12)


def test_coriolis_terms_do_no_work(rng):
    """With τ = 0, no damping, neutral buoyancy and no current: d/dt(½ νᵀMν) = νᵀ(−C(ν)ν) = 0."""
    n = 100
    theta = random_theta(rng, n)
    theta[:, 6:14] = 0.0  # no damping
    theta[:, dyn.THETA_INDEX["volume_m3"]] = (
        theta[:, dyn.THETA_INDEX["mass_kg"]] / theta[:, dyn.THETA_INDEX["water_density_kg_m3"]]
    )
    x = random_states(rng, n)
    xdot = dyn.rhs(x, np.zeros((n, 4)), None, None, theta)
    m_diag = np.stack([dyn.VehicleParams.from_vector(t).inertia_diagonal for t in theta])
    power = np.sum(x[:, 4:8] * m_diag * xdot[:, 4:8], axis=1)
    np.testing.assert_allclose(power, 0.0, atol=1e-12)
    # the hydrodynamic Coriolis term alone, with a current: ν_rᵀ C_A(ν_r) ν_r = 0
    a_u, a_v = 6.36, 7.12
    ur, vr, r = rng.normal(size=(3, n))
    ca_nu = np.stack([-a_v * vr * r, a_u * ur * r, (a_v - a_u) * ur * vr], axis=1)
    np.testing.assert_allclose(np.sum(np.stack([ur, vr, r], 1) * ca_nu, 1), 0.0, atol=1e-12)


def test_damping_dissipates_energy(rng):
    p = dyn.bluerov2_heavy().with_neutral_buoyancy()
    theta = p.to_vector()
    x = random_states(rng, 8)
    m_diag = p.inertia_diagonal

    def energy(state):
        return 0.5 * np.sum(m_diag * state[:, 4:8] ** 2, axis=1)

    xdot = dyn.rhs(x, np.zeros((8, 4)), None, None, theta)
    assert np.all(np.sum(x[:, 4:8] * m_diag * xdot[:, 4:8], axis=1) < 0)
    energies = [energy(x)]
    for _ in range(100):
        x = dyn.rk4_step(x, np.zeros((8, 4)), 0.05, theta, None, surface=False)
        energies.append(energy(x))
    energies = np.array(energies)
    assert np.all(np.diff(energies, axis=0) < 0)
    assert np.all(energies[-1] < 0.05 * energies[0])


def test_steady_surge_speed_under_40_newton():
    p = dyn.bluerov2_heavy().with_neutral_buoyancy()
    closed_form = (-13.7 + np.sqrt(13.7**2 + 4 * 141 * 40.0)) / (2 * 141)
    assert closed_form == pytest.approx(0.486253, abs=1e-6)
    x = np.zeros((1, 8))
    x[0, 2] = -2.0
    tau = np.array([[40.0, 0.0, 0.0, 0.0]])
    for _ in range(400):  # 20 s ≫ the 0.13 s large-signal time constant
        x = dyn.rk4_step(x, tau, 0.05, p.to_vector(), None, surface=False)
    assert x[0, 4] == pytest.approx(0.486253, abs=1e-6)
    assert x[0, 4] == pytest.approx(closed_form, abs=1e-12)
    assert abs(x[0, 5]) < 1e-15 and abs(x[0, 7]) < 1e-15


def test_surface_floats_a_buoyant_vehicle_and_drops_a_flying_one():
    p = dataclasses.replace(dyn.bluerov2_heavy(), mass_kg=0.7 * 13.5)  # 30 % lighter, same hull
    theta = p.to_vector()
    h = p.hull_height_m
    z_float = h * (0.5 - p.weight_n / p.buoyancy_n)
    x = np.zeros((2, 8))
    x[0, 2] = -1.0  # released at depth
    x[1, 2] = 0.5  # above the water
    zs = []
    for _ in range(1200):  # 60 s
        x = dyn.rk4_step(x, np.zeros((2, 4)), 0.05, theta, None, surface=True)
        zs.append(x[:, 2].copy())
    zs = np.array(zs)
    assert np.all(zs[:, 0] <= h)  # never above + one hull height
    np.testing.assert_allclose(zs[-1], z_float, atol=1e-4)  # both settle afloat
    assert abs(z_float) < h / 2
    assert zs[-1, 1] < zs[0, 1]  # the flying one came down
    # thrust fades too: 80 N up on a neutral vehicle cannot lift it out of the water; it parks
    # where s(z) (B + 80 N) = W
    neutral = dyn.bluerov2_heavy().with_neutral_buoyancy()
    y = np.zeros((1, 8))
    for _ in range(600):
        y = dyn.rk4_step(y, np.array([[0, 0, 80.0, 0]]), 0.05, neutral.to_vector(), None,
                         surface=True)
    z_park = h * (0.5 - neutral.weight_n / (neutral.buoyancy_n + 80.0))
    assert y[0, 2] == pytest.approx(z_park, abs=1e-4)
    assert -h / 2 < y[0, 2] < h / 2


def test_surface_fraction_shape():
    z = np.array([-1.0, -0.125, 0.0, 0.0625, 0.125, 1.0])
    s = dyn.submerged_fraction(NUMPY, z, 0.25)
    np.testing.assert_allclose(s, [1.0, 1.0, 0.5, 0.25, 0.0, 0.0])


def test_batching_equals_loop(rng):
    n = 64
    x = random_states(rng, n, depth=(-0.5, 0.2))
    tau = rng.uniform(-40, 40, (n, 4))
    vc = rng.uniform(-0.1, 0.1, (n, 3))
    G = rng.uniform(-0.05, 0.05, (n, 3, 3))
    theta = random_theta(rng, n)
    batch = dyn.rhs(x, tau, vc, G, theta, surface=True)
    loop = np.concatenate([dyn.rhs(x[k:k + 1], tau[k:k + 1], vc[k:k + 1], G[k:k + 1],
                                   theta[k:k + 1], surface=True) for k in range(n)])
    np.testing.assert_array_equal(batch, loop)
    single = dyn.rhs(x[3], tau[3], vc[3], G[3], theta[3], surface=True)
    np.testing.assert_array_equal(single, batch[3])


# --------------------------------------------------------------------------- RK4
def shear_field_numpy(points, t=0.0):
    """A test field v = v0 + A p (linear shear) with its Jacobian A."""
    v0 = np.array([0.02, -0.01, 0.005])
    A = np.array([[0.0, 0.01, -0.02], [0.015, 0.0, 0.01], [0.0, -0.005, 0.0]])
    pts = np.atleast_2d(points)
    return v0 + pts @ A.T, np.broadcast_to(A, (pts.shape[0], 3, 3)).copy()


def shear_field_casadi(p, params):
    v0 = ca.DM([0.02, -0.01, 0.005])
    A = ca.DM([[0.0, 0.01, -0.02], [0.015, 0.0, 0.01], [0.0, -0.005, 0.0]])
    return v0 + ca.mtimes(A, p)


@pytest.mark.parametrize("surface", [False, True])
def test_casadi_rk4_matches_numpy_rk4(rng, surface):
    n = 6
    x = random_states(rng, n, depth=(-0.3, 0.1) if surface else (-3.0, -0.5))
    tau = rng.uniform(-40, 40, (n, 4))
    theta = random_theta(rng, n)
    step_np = dyn.rk4_step(x, tau, 0.05, theta, shear_field_numpy, surface=surface)
    step_ca = dyn.casadi_rk4_step(shear_field_casadi, 0, surface=surface)
    for k in range(n):
        ref = casadi_eval(step_ca, x[k], tau[k], 0.05, theta[k], ca.DM.zeros(0, 1))
        np.testing.assert_allclose(step_np[k], ref, rtol=0, atol=1e-12)
    # no current: the flow-free CasADi step equals the numpy one with flow_fn=None
    free_ca = dyn.casadi_rk4_step(None, surface=surface)
    free_np = dyn.rk4_step(x, tau, 0.05, theta, None, surface=surface)
    np.testing.assert_allclose(
        free_np[0], casadi_eval(free_ca, x[0], tau[0], 0.05, theta[0], ca.DM.zeros(0, 1)),
        atol=1e-12)


def test_casadi_rk4_with_rbf_flow_matches_numpy_plant_step(rng):
    """The symbolic step with α as a parameter equals the numpy step driven by RBFField."""
    alpha = flow.make_alpha([0.6, -0.4, 0.3], [[0, 1, -1], [1.5, 2, 0.2], [-1, 0.5, -0.8]],
                            [1.4, 1.7, 1.2])
    field = flow.RBFField(alpha)
    n = 5
    x = random_states(rng, n)
    tau = rng.uniform(-40, 40, (n, 4))
    theta = random_theta(rng, n)
    ref = dyn.rk4_step(x, tau, 0.05, theta, field.velocity_and_jacobian, surface=False)
    for flow_expr in (flow.rbf_velocity_casadi, flow.rbf_velocity_casadi_function(3)):
        step = dyn.casadi_rk4_step(flow_expr, alpha.size, surface=False)
        for k in range(n):
            out = casadi_eval(step, x[k], tau[k], 0.05, theta[k], alpha.ravel())
            np.testing.assert_allclose(out, ref[k], rtol=0, atol=1e-12)


def test_casadi_rk4_with_parametric_constant_current_and_theta_sensitivity(rng):
    step = dyn.casadi_rk4_step(lambda p, v0: v0, 3, surface=False)
    x = random_states(rng, 1)[0]
    tau = rng.uniform(-20, 20, 4)
    theta = dyn.bluerov2_heavy().to_vector()
    v0 = np.array([0.03, -0.02, 0.01])
    ref = dyn.rk4_step(x[None], tau[None], 0.1, theta, lambda pts, t: (
        np.broadcast_to(v0, pts.shape), np.zeros((pts.shape[0], 3, 3))), surface=False)[0]
    np.testing.assert_allclose(casadi_eval(step, x, tau, 0.1, theta, v0), ref, atol=1e-12)
    # θ is a symbolic input: d x_next / d mass by AD equals central differences
    th = ca.SX.sym("th", dyn.N_THETA)
    sens = ca.Function("s", [th], [ca.jacobian(step(x, tau, 0.1, th, v0), th)])
    j_ad = np.asarray(sens(theta))
    k = dyn.THETA_INDEX["mass_kg"]
    h = 1e-5
    tp, tm = theta.copy(), theta.copy()
    tp[k] += h
    tm[k] -= h
    j_fd = (casadi_eval(step, x, tau, 0.1, tp, v0) - casadi_eval(step, x, tau, 0.1, tm, v0)) / (
        2 * h)
    np.testing.assert_allclose(j_ad[:, k], j_fd, rtol=1e-6, atol=1e-10)


def test_rk4_fourth_order_convergence():
    theta = dyn.bluerov2_heavy().to_vector()
    x0 = np.array([[0, 0, -1.0, 0.3, 0.2, -0.1, 0.05, 0.4]])
    tau = np.array([[20.0, 5.0, -3.0, 0.5]])

    def run(dt):
        x = x0.copy()
        for _ in range(int(round(2.0 / dt))):
            x = dyn.rk4_step(x, tau, dt, theta, shear_field_numpy, surface=False)
        return x

    ref = run(0.005)
    e1 = np.max(np.abs(run(0.1) - ref))
    e2 = np.max(np.abs(run(0.05) - ref))
    assert 12 < e1 / e2 < 20  # ≈ 2^4


def test_saturate_thrust():
    tau = np.array([[100.0, -100.0, 5.0, -20.0], [0.0, 0.0, 0.0, 0.0]])
    out = dyn.saturate_thrust(tau, [80, 80, 80, 10])
    np.testing.assert_array_equal(out, [[80, -80, 5, -10], [0, 0, 0, 0]])
    with pytest.raises(ValueError):
        dyn.saturate_thrust(tau, [-1, 1, 1, 1])


def test_vehicle_params_come_from_the_config():
    """One source of the defaults: the config section (hull 0.15 m there, no library default)."""
    from dtrepro.config import TwinErrorConfig, VehicleParamsConfig

    cfg = VehicleParamsConfig()
    p = dyn.VehicleParams.from_config(cfg)
    assert p.hull_height_m == cfg.hull_height_m
    assert p.gravity_m_s2 == cfg.gravity_m_s2
    assert p.weight_n == pytest.approx(p.buoyancy_n)  # volume_m3: null trims neutral
    assert all(f.default is dataclasses.MISSING for f in dataclasses.fields(dyn.VehicleParams))
    errors = TwinErrorConfig(mass_factor=0.9, added_mass_factor=1.1)
    twin = p.with_twin_errors(errors)
    assert twin.mass_kg == pytest.approx(0.9 * p.mass_kg)
    assert twin.added_mass == pytest.approx(tuple(1.1 * a for a in p.added_mass))
    assert twin.linear_damping == pytest.approx(
        tuple(errors.linear_damping_factor * d for d in p.linear_damping)
    )
    assert twin.volume_m3 == pytest.approx(0.9 * p.volume_m3)  # the inertia: the trim kept
    assert twin.weight_n == pytest.approx(twin.buoyancy_n)
    heavy = p.with_twin_errors(TwinErrorConfig(weight_factor=1.05))  # the trim itself
    assert heavy.volume_m3 == p.volume_m3
    assert heavy.weight_n - heavy.buoyancy_n == pytest.approx(0.05 * p.weight_n)
