"""Tests for dtrepro.flow: eq (2)-(3), its Jacobian, the reading match and the vortex truth."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from dtrepro.flow import (
    FlowField,
    RBFField,
    TidalField,
    UniformField,
    VortexField,
    VortexTube,
    _swirl_profile,
    alpha_from_vector,
    alpha_to_vector,
    field_on_grid,
    make_alpha,
    rbf_jacobian_casadi,
    rbf_truth_for_scenario,
    rbf_velocity,
    rbf_velocity_and_jacobian,
    rbf_velocity_casadi,
    rbf_velocity_casadi_function,
    rbf_weights_for_reading,
    tidal_truth_for_reading,
    vortex_truth_for_reading,
)

# The paper's three ADCP readings (p_c in m, v^c in m/s), READING-NOTES "Scenarios".
READINGS = {
    "pool": (np.array([1.0, 4.6, -0.2]), np.array([-0.017, 0.052, -0.038])),
    "lake": (np.array([3.5, 4.1, -0.3]), np.array([0.1, -0.12, -0.08])),
    "sea": (np.array([4.5, 5.3, -0.4]), np.array([-0.2, -0.28, -0.15])),
}
WORKSPACE_LOWER = np.array([-3.0, -1.0, -2.0])
WORKSPACE_UPPER = np.array([5.0, 8.0, 0.0])

# Suggested default neurons (docs/notes/flow.md): P = 4, sigma = 2.5 m.
SUGGESTED_CENTRES = np.array(
    [[-1.0, 1.0, 0.0], [3.0, 1.0, -2.0], [-1.0, 6.0, -2.0], [3.0, 6.0, 0.0]]
)
SUGGESTED_WIDTHS = np.full(4, 2.5)


def suggested_vortex_tubes() -> tuple[VortexTube, ...]:
    """Suggested out-of-class truth geometry (docs/notes/flow.md); circulations are solved."""
    return (
        VortexTube([-1.0, 2.0, -1.0], [0.0, 0.0, 1.0], 1.0, 1.5, 3.0),
        VortexTube([3.0, 6.0, -1.0], [0.0, 0.0, 1.0], 1.0, 1.5, 3.0),
        VortexTube([1.0, 4.0, -1.0], [1.0, 1.0, 0.0], 1.0, 1.5, 3.0),
    )


def random_alpha(rng: np.random.Generator, n_neurons: int) -> np.ndarray:
    return make_alpha(
        rng.normal(0.0, 0.5, n_neurons),
        rng.uniform(WORKSPACE_LOWER, WORKSPACE_UPPER, (n_neurons, 3)),
        rng.uniform(1.0, 3.0, n_neurons),
    )


def random_points(rng: np.random.Generator, count: int) -> np.ndarray:
    return rng.uniform(WORKSPACE_LOWER - 1.0, WORKSPACE_UPPER + 1.0, (count, 3))


def random_vortex_field(rng: np.random.Generator) -> VortexField:
    tubes = tuple(
        VortexTube(
            rng.uniform(WORKSPACE_LOWER, WORKSPACE_UPPER),
            rng.normal(size=3),
            rng.normal(0.0, 1.0),
            rng.uniform(0.5, 2.0),
            axial_length if axial_length > 0 else np.inf,
        )
        for axial_length in (2.0, 3.5, -1.0, 1.5)
    )
    return VortexField(tubes, rng.normal(0.0, 0.05, 3))


def random_tidal_field(rng: np.random.Generator) -> TidalField:
    return TidalField(
        reference_m=rng.uniform(WORKSPACE_LOWER, WORKSPACE_UPPER),
        speed_mps=rng.uniform(0.02, 0.3),
        heading_rad=rng.uniform(-np.pi, np.pi),
        vertical_mps=rng.normal(0.0, 0.05),
        shear_depth_m=rng.uniform(1.0, 4.0),
        veer_rad_per_m=rng.normal(0.0, 0.5),
        cross_shear_fraction=rng.uniform(-0.8, 0.8),
        cross_shear_width_m=rng.uniform(1.0, 4.0),
        tidal_period_s=rng.uniform(100.0, 5e4),
    )


def make_field(rng: np.random.Generator, kind: str, n_neurons: int) -> FlowField:
    if kind == "rbf":
        return RBFField(random_alpha(rng, n_neurons))
    return random_vortex_field(rng) if kind == "vortex" else random_tidal_field(rng)


def central_difference_jacobian(flow: FlowField, points: np.ndarray, step: float) -> np.ndarray:
    jac = np.zeros((points.shape[0], 3, 3))
    for b in range(3):
        offset = np.zeros(3)
        offset[b] = step
        difference = flow.velocity(points + offset) - flow.velocity(points - offset)
        jac[:, :, b] = difference / (2 * step)
    return jac


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20240611)


# ------------------------------------------------------------------------------- divergence


@pytest.mark.parametrize("kind", ["rbf", "vortex", "tidal"])
def test_divergence_free_analytic_and_finite_difference(rng, kind):
    for _ in range(5):
        flow = make_field(rng, kind, 6)
        points = random_points(rng, 200)
        v, jac = flow.velocity_and_jacobian(points)
        assert np.max(np.abs(v)) > 1e-3  # non-trivial field
        assert np.max(np.abs(np.trace(jac, axis1=1, axis2=2))) <= 1e-10
        fd_div = np.trace(central_difference_jacobian(flow, points, 1e-5), axis1=1, axis2=2)
        assert np.max(np.abs(fd_div)) <= 1e-7


# --------------------------------------------------------------------- eq (3) == eq (2)


def test_eq3_equals_eq2_second_derivatives_by_casadi(rng):
    for n_neurons in (1, 4, 9):
        alpha = random_alpha(rng, n_neurons)
        p = ca.SX.sym("p", 3)
        phi = 0
        for omega, cx, cy, cz, sigma in alpha:
            r2 = (p[0] - cx) ** 2 + (p[1] - cy) ** 2 + (p[2] - cz) ** 2
            phi = phi + omega * ca.exp(-r2 / (2 * sigma**2))
        hess, _ = ca.hessian(phi, p)
        v_eq2 = ca.vertcat(0.5 * hess[1, 2], -hess[0, 2], 0.5 * hess[0, 1])
        f_eq2 = ca.Function("v_eq2", [p], [v_eq2])
        points = random_points(rng, 50)
        v_eq3 = rbf_velocity(points, alpha)
        v_ref = np.array([np.array(f_eq2(x)).ravel() for x in points])
        scale = np.max(np.abs(v_ref))
        assert scale > 0
        np.testing.assert_allclose(v_eq3, v_ref, rtol=1e-12, atol=1e-12 * scale)


def test_eq3_known_value_single_neuron():
    # One neuron at the origin, omega = 2, sigma = 1, at p = (1, 1, 1):
    # phi = 2 e^{-3/2}; v = phi * [0.5, -1, 0.5].
    alpha = make_alpha([2.0], [[0.0, 0.0, 0.0]], [1.0])
    phi = 2.0 * np.exp(-1.5)
    np.testing.assert_allclose(
        rbf_velocity(np.array([1.0, 1.0, 1.0]), alpha),
        phi * np.array([0.5, -1.0, 0.5]),
        rtol=1e-15,
    )


# ------------------------------------------------------------------------ numpy == CasADi


@pytest.mark.parametrize("symbolic", ["SX", "MX"])
def test_numpy_equals_casadi(rng, symbolic):
    for n_neurons in (1, 4, 16):
        alpha = random_alpha(rng, n_neurons)
        function = rbf_velocity_casadi_function(n_neurons, symbolic)
        points = random_points(rng, 40)
        v_np, jac_np = rbf_velocity_and_jacobian(points, alpha)
        scale_v, scale_g = np.max(np.abs(v_np)), np.max(np.abs(jac_np))
        for k, point in enumerate(points):
            v_ca, jac_ca = function(point, alpha_to_vector(alpha))
            np.testing.assert_allclose(
                np.array(v_ca).ravel(), v_np[k], rtol=1e-12, atol=1e-12 * scale_v
            )
            np.testing.assert_allclose(
                np.array(jac_ca), jac_np[k], rtol=1e-12, atol=1e-12 * scale_g
            )


def test_casadi_accepts_numeric_inputs_and_gives_column(rng):
    alpha = random_alpha(rng, 3)
    point = random_points(rng, 1)[0]
    v_dm = rbf_velocity_casadi(point, alpha_to_vector(alpha))
    assert isinstance(v_dm, ca.DM) and v_dm.shape == (3, 1)
    np.testing.assert_allclose(np.array(v_dm).ravel(), rbf_velocity(point, alpha), rtol=1e-13)


def test_casadi_rejects_matrix_alpha(rng):
    alpha = random_alpha(rng, 3)
    with pytest.raises(ValueError, match="5P vector"):
        rbf_velocity_casadi(np.zeros(3), ca.DM(alpha))  # casadi would flatten column-major


def test_casadi_analytic_jacobian_equals_symbolic_jacobian(rng):
    alpha = random_alpha(rng, 5)
    p = ca.SX.sym("p", 3)
    a = ca.SX.sym("a", 25)
    v = rbf_velocity_casadi(p, a)
    f = ca.Function("f", [p, a], [rbf_jacobian_casadi(p, a), ca.jacobian(v, p)])
    for point in random_points(rng, 20):
        analytic, symbolic = f(point, alpha_to_vector(alpha))
        scale = np.max(np.abs(np.array(symbolic)))
        np.testing.assert_allclose(
            np.array(analytic), np.array(symbolic), rtol=1e-12, atol=1e-12 * scale
        )


def test_casadi_parameter_jacobian_is_available(rng):
    # The estimator differentiates v with respect to alpha (eq 7): check d v / d omega, which
    # is the per-neuron unit-weight velocity since v is linear in omega.
    alpha = random_alpha(rng, 4)
    p = ca.SX.sym("p", 3)
    a = ca.SX.sym("a", 20)
    dv_da = ca.Function("dv_da", [p, a], [ca.jacobian(rbf_velocity_casadi(p, a), a)])
    point = random_points(rng, 1)[0]
    jac = np.array(dv_da(point, alpha_to_vector(alpha)))
    for neuron in range(4):
        unit = alpha[neuron : neuron + 1].copy()
        unit[0, 0] = 1.0
        np.testing.assert_allclose(
            jac[:, 5 * neuron], rbf_velocity(point, unit), rtol=1e-12, atol=1e-15
        )


# -------------------------------------------------------------------------- Jacobian vs FD


@pytest.mark.parametrize("kind", ["rbf", "vortex", "tidal"])
def test_jacobian_matches_central_differences(rng, kind):
    for _ in range(5):
        flow = make_field(rng, kind, 5)
        points = random_points(rng, 100)
        _, jac = flow.velocity_and_jacobian(points)
        fd = central_difference_jacobian(flow, points, 1e-5)
        scale = np.max(np.abs(jac))
        assert scale > 1e-4
        np.testing.assert_allclose(jac, fd, rtol=1e-6, atol=1e-6 * scale)


def test_velocity_and_jacobian_velocity_agrees_with_velocity(rng):
    alpha = random_alpha(rng, 7)
    points = random_points(rng, 30)
    v, _ = rbf_velocity_and_jacobian(points, alpha)
    np.testing.assert_array_equal(v.shape, (30, 3))
    np.testing.assert_allclose(v, rbf_velocity(points, alpha), rtol=1e-14, atol=1e-18)


def test_single_point_shapes(rng):
    alpha = random_alpha(rng, 4)
    point = random_points(rng, 1)[0]
    v, jac = rbf_velocity_and_jacobian(point, alpha)
    assert v.shape == (3,) and jac.shape == (3, 3)
    vortex = random_vortex_field(rng)
    v, jac = vortex.velocity_and_jacobian(point)
    assert v.shape == (3,) and jac.shape == (3, 3)


# ------------------------------------------------------------------ matching the ADCP reading


@pytest.mark.parametrize("scenario", list(READINGS))
def test_rbf_weights_reproduce_reading(scenario):
    p_c, v_c = READINGS[scenario]
    weights = rbf_weights_for_reading(SUGGESTED_CENTRES, SUGGESTED_WIDTHS, p_c, v_c)
    assert weights.shape == (4,)
    alpha = make_alpha(weights, SUGGESTED_CENTRES, SUGGESTED_WIDTHS)
    np.testing.assert_allclose(rbf_velocity(p_c, alpha), v_c, rtol=0, atol=1e-12)
    truth = rbf_truth_for_scenario(SUGGESTED_CENTRES, SUGGESTED_WIDTHS, p_c, v_c)
    np.testing.assert_allclose(truth.velocity(p_c), v_c, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(truth.alpha[:, 0], weights)


@pytest.mark.parametrize("scenario", list(READINGS))
def test_suggested_layout_mean_speed_is_of_the_order_of_the_reading(scenario):
    p_c, v_c = READINGS[scenario]
    truth = rbf_truth_for_scenario(SUGGESTED_CENTRES, SUGGESTED_WIDTHS, p_c, v_c)
    _, v = field_on_grid(truth, WORKSPACE_LOWER, WORKSPACE_UPPER, (17, 19, 5))
    ratio = np.linalg.norm(v, axis=1).mean() / np.linalg.norm(v_c)
    assert 0.5 < ratio < 2.0


def test_rbf_weights_are_minimum_norm(rng):
    centres = rng.uniform(WORKSPACE_LOWER, WORKSPACE_UPPER, (7, 3))
    widths = rng.uniform(1.5, 3.0, 7)
    p_c, v_c = READINGS["lake"]
    weights = rbf_weights_for_reading(centres, widths, p_c, v_c)
    basis = np.column_stack(
        [
            rbf_velocity(p_c, make_alpha([1.0], centres[i : i + 1], widths[i : i + 1]))
            for i in range(7)
        ]
    )
    np.testing.assert_allclose(basis @ weights, v_c, atol=1e-12)
    np.testing.assert_allclose(weights, np.linalg.pinv(basis) @ v_c, rtol=1e-9, atol=1e-12)
    # Any null-space direction added increases the norm.
    null_space = np.linalg.svd(basis)[2][3:]
    assert np.allclose(null_space @ weights, 0.0, atol=1e-10)


def test_rbf_weights_rank_deficient_raises():
    p_c, v_c = READINGS["pool"]
    # All centres share y with p_c: y - c^y = 0 kills v_x and v_z for every neuron (rank 1).
    centres = np.array([[-1.0, 4.6, 0.0], [3.0, 4.6, -2.0], [-2.0, 4.6, -1.0], [4.0, 4.6, -0.5]])
    with pytest.raises(ValueError, match="rank-deficient"):
        rbf_weights_for_reading(centres, np.full(4, 2.5), p_c, v_c)
    # Fewer than three neurons can never match a 3-D reading.
    with pytest.raises(ValueError):
        rbf_weights_for_reading(SUGGESTED_CENTRES[:2], SUGGESTED_WIDTHS[:2], p_c, v_c)
    # Far from every neuron the basis underflows to zero.
    with pytest.raises(ValueError):
        rbf_weights_for_reading(SUGGESTED_CENTRES, np.full(4, 0.01), p_c, v_c)


# ------------------------------------------------------------------------------ vortex truth


@pytest.mark.parametrize("scenario", list(READINGS))
@pytest.mark.parametrize("mode", ["circulations", "uniform"])
def test_vortex_matched_to_reading_reproduces_it(scenario, mode):
    p_c, v_c = READINGS[scenario]
    truth = vortex_truth_for_reading(suggested_vortex_tubes(), p_c, v_c, mode=mode)
    np.testing.assert_allclose(truth.velocity(p_c), v_c, rtol=0, atol=1e-12)
    if mode == "circulations":
        np.testing.assert_array_equal(truth.uniform_mps, np.zeros(3))
        _, v = field_on_grid(truth, WORKSPACE_LOWER, WORKSPACE_UPPER, (17, 19, 5))
        ratio = np.linalg.norm(v, axis=1).mean() / np.linalg.norm(v_c)
        assert 0.5 < ratio < 2.5


def test_vortex_circulation_mode_rank_deficient_raises():
    p_c, v_c = READINGS["pool"]
    parallel = tuple(VortexTube([x, 2.0, -1.0], [0, 0, 1], 1.0, 1.5) for x in (-1.0, 0.0, 3.0))
    with pytest.raises(ValueError, match="rank-deficient"):  # all swirls horizontal at p_c
        vortex_truth_for_reading(parallel, p_c, v_c)


# ------------------------------------------------------------------------------- tidal truth


TIDAL_SHAPE = dict(
    shear_depth_m=2.0,
    veer_rad_per_m=0.3,
    cross_shear_fraction=0.5,
    cross_shear_width_m=2.0,
    tidal_period_s=44712.0,
)


@pytest.mark.parametrize("scenario", list(READINGS))
def test_tidal_matched_to_reading_reproduces_it(scenario):
    p_c, v_c = READINGS[scenario]
    truth = tidal_truth_for_reading(p_c, v_c, **TIDAL_SHAPE)
    np.testing.assert_allclose(truth.velocity(p_c), v_c, rtol=0, atol=1e-15)
    _, v = field_on_grid(truth, WORKSPACE_LOWER, WORKSPACE_UPPER, (17, 19, 5))
    speed = np.linalg.norm(v, axis=1)
    assert 0.3 < speed.mean() / np.linalg.norm(v_c) < 3.0  # the reading sets its scale
    assert speed.std() > 0.1 * speed.mean()  # sheared, not uniform: out of the RBF class


def test_tidal_vertical_reading_has_no_horizontal_stream():
    truth = tidal_truth_for_reading([0.0, 0.0, -1.0], [0.0, 0.0, 0.04], **TIDAL_SHAPE)
    assert truth.speed_mps == 0.0
    np.testing.assert_allclose(truth.velocity([0.0, 0.0, -1.0]), [0.0, 0.0, 0.04], atol=1e-15)


def test_tidal_known_values():
    """Depth decay, veering and cross-stream shear from their formulas, at hand-picked points."""
    truth = tidal_truth_for_reading([1.0, 2.0, -0.5], [0.1, 0.0, 0.0], **TIDAL_SHAPE)
    # 1 m deeper: speed x exp(-1/2), heading veered by -0.3 rad (kappa x height)
    np.testing.assert_allclose(
        truth.velocity([1.0, 2.0, -1.5]),
        0.1 * np.exp(-0.5) * np.array([np.cos(-0.3), np.sin(-0.3), 0.0]),
        atol=1e-15,
    )
    # 2 m across the stream (+y for a stream along +x): 0.1 (1 + 0.5 tanh(1)) along x
    np.testing.assert_allclose(
        truth.velocity([1.0, 4.0, -0.5]), [0.1 * (1 + 0.5 * np.tanh(1.0)), 0.0, 0.0], atol=1e-15
    )


def test_tidal_turns_with_the_tide():
    p_c, v_c = READINGS["lake"]
    truth = tidal_truth_for_reading(p_c, v_c, **TIDAL_SHAPE)
    quarter = truth.velocity(p_c, t=TIDAL_SHAPE["tidal_period_s"] / 4)
    np.testing.assert_allclose(quarter, [-v_c[1], v_c[0], v_c[2]], atol=1e-15)
    np.testing.assert_allclose(truth.velocity(p_c, t=60.0), v_c, atol=2e-3)  # slow over a survey


def test_tidal_rejects_bad_shape():
    with pytest.raises(ValueError, match="positive"):
        tidal_truth_for_reading([0, 0, -1], [0.1, 0, 0], **{**TIDAL_SHAPE, "shear_depth_m": 0.0})


def test_lamb_oseen_known_answer():
    circulation, core = 0.7, 0.4
    tube = VortexTube([0.0, 2.0, -1.0], [0.0, 0.0, 2.0], circulation, core)  # axis +z, infinite
    field = VortexField((tube,))
    for radius in (1e-4, 0.1, 0.4, 0.448, 1.0, 3.0):
        point = np.array([radius, 2.0, 5.0])
        speed = circulation / (2 * np.pi * radius) * -np.expm1(-(radius**2) / core**2)
        # Positive circulation about +z: at +x the flow is along +y.
        np.testing.assert_allclose(field.velocity(point), [0.0, speed, 0.0], rtol=1e-12, atol=1e-18)
    # On the axis: zero velocity, solid-body rotation with rate Gamma / (2 pi r_c^2).
    v, jac = field.velocity_and_jacobian(np.array([0.0, 2.0, -3.0]))
    rate = circulation / (2 * np.pi * core**2)
    np.testing.assert_allclose(v, 0.0, atol=1e-18)
    np.testing.assert_allclose(
        jac, [[0, -rate, 0], [rate, 0, 0], [0, 0, 0]], rtol=1e-14, atol=1e-18
    )


def test_vortex_axial_fade():
    tube = VortexTube([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], 1.0, 0.5, 2.0)
    field = VortexField((tube,))
    near = field.velocity(np.array([0.0, 0.5, 0.0]))
    far = field.velocity(np.array([3.0, 0.5, 0.0]))
    np.testing.assert_allclose(far, near * np.exp(-(3.0**2) / (2 * 2.0**2)), rtol=1e-14)


def test_swirl_profile_series_is_continuous():
    below = np.array([1e-2 * (1 - 1e-12)])
    above = np.array([1e-2 * (1 + 1e-12)])
    g_below, gp_below = _swirl_profile(below)
    g_above, gp_above = _swirl_profile(above)
    np.testing.assert_allclose(g_below, g_above, rtol=1e-13)
    np.testing.assert_allclose(gp_below, gp_above, rtol=1e-10)
    g0, gp0 = _swirl_profile(np.array([0.0]))
    np.testing.assert_allclose([g0[0], gp0[0]], [1.0, -0.5])


# --------------------------------------------------------------------------- other fields


def test_uniform_field():
    field = UniformField(np.array([0.1, -0.2, 0.05]))
    points = np.zeros((4, 3))
    v, jac = field.velocity_and_jacobian(points)
    np.testing.assert_array_equal(v, np.tile([0.1, -0.2, 0.05], (4, 1)))
    np.testing.assert_array_equal(jac, np.zeros((4, 3, 3)))
    assert isinstance(field, FlowField)


def test_fields_are_immutable(rng):
    field = RBFField(random_alpha(rng, 3))
    with pytest.raises(ValueError):
        field.alpha[0, 0] = 1.0
    assert field.n_neurons == 3
    np.testing.assert_array_equal(alpha_from_vector(field.alpha_vector), field.alpha)


def test_alpha_vector_is_row_major():
    alpha = make_alpha([1.0, 2.0], [[3.0, 4.0, 5.0], [6.0, 7.0, 8.0]], [9.0, 10.0])
    np.testing.assert_array_equal(alpha_to_vector(alpha), [1, 3, 4, 5, 9, 2, 6, 7, 8, 10])


def test_field_on_grid_layout():
    field = UniformField(np.array([1.0, 0.0, 0.0]))
    points, v = field_on_grid(field, [-1.0, 0.0, -2.0], [1.0, 1.0, 0.0], (3, 2, 5))
    assert points.shape == (30, 3) and v.shape == (30, 3)
    grid = points.reshape(3, 2, 5, 3)
    np.testing.assert_allclose(grid[:, 0, 0, 0], [-1.0, 0.0, 1.0])
    np.testing.assert_allclose(grid[0, 0, :, 2], np.linspace(-2.0, 0.0, 5))
