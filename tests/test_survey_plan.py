"""The survey's plans (dtrepro.survey_plan, ``flow.survey.plan``): the coverage legs' geometry,
the carrot's pace, the refusals, and the stage flying the plan."""

from __future__ import annotations

import numpy as np
import pytest

from dtrepro import survey_plan as sp
from dtrepro.config import load_scenario
from dtrepro.stages import flow as flow_stage

LOWER, UPPER = np.array([-2.0, -0.5, -1.3]), np.array([2.0, 6.4, 0.0])
STARTS = np.array([[-0.9, 0.5, -0.3], [0.9, 0.5, -0.3], [-1.5, 0.0, -1.0], [1.5, 0.0, -1.0]])


def test_operating_box_is_the_grown_box_capped_at_the_surface():
    lower, upper = sp.operating_box(np.array([[0.0, 0.0, -1.0], [1.0, 2.0, -0.1]]),
                                    np.array([0.5, 0.5, 0.3]))
    np.testing.assert_allclose(lower, [-0.5, -0.5, -1.3])
    np.testing.assert_allclose(upper, [1.5, 2.5, 0.0])


def test_coverage_strips_are_shared_out_by_start_x_and_stay_in_the_region():
    paths = sp.coverage_path(STARTS, LOWER, UPPER, legs=2, max_goal_depth_m=-0.3)
    assert [p.shape for p in paths] == [(5, 3)] * 4
    # AUV 3 starts leftmost (x = -1.5): strip [-2, -1]; AUV 4 rightmost: strip [1, 2]
    strips = {i: (p[1:, 0].min(), p[1:, 0].max()) for i, p in enumerate(paths)}
    assert strips[2] == pytest.approx((-1.75, -1.25)) and strips[3] == pytest.approx((1.25, 1.75))
    assert strips[0] == pytest.approx((-0.75, -0.25)) and strips[1] == pytest.approx((0.25, 0.75))
    for p in paths:
        legs = p[1:]
        assert np.all(legs >= LOWER - 1e-12) and np.all(legs <= UPPER + 1e-12)
        # legs along y from the end nearer the start, then back; depths between the levels
        np.testing.assert_allclose(legs[:, 1], [-0.5, 6.4, 6.4, -0.5])
        deep, shallow = -1.3 + 0.25 * 1.3, -0.325
        assert set(np.round(legs[:, 2], 9)) == {round(deep, 9), round(shallow, 9)}
        assert legs[0, 2] != legs[1, 2]  # each leg a diagonal in depth
    # neighbouring strips run their first leg in opposite depth directions
    assert paths[2][1, 2] != paths[0][1, 2]


def test_carrot_moves_at_the_speed_and_stops_at_the_path_end():
    path = np.array([[0.0, 0.0, -1.0], [3.0, 0.0, -1.0], [3.0, 4.0, -1.0]])
    goals = sp.carrot_goals([path], speed_mps=0.5, dt_s=0.1, n_steps=200)
    steps = np.linalg.norm(np.diff(goals[:, 0], axis=0), axis=1)
    assert steps[:100] == pytest.approx(0.05, abs=1e-12)  # 5 m at 0.5 m/s: 10 s = 100 steps
    assert np.all(steps[140:] == 0.0)
    np.testing.assert_allclose(goals[-1, 0], path[-1])
    np.testing.assert_allclose(goals[60, 0], [3.0, 0.0, -1.0])  # the corner at 3 m = 6 s


def test_coverage_plan_problems_name_their_field():
    assert sp.coverage_track_problem(STARTS, LOWER, UPPER, 1, -0.3, 0.15, 60.0) is None
    field, reason = sp.coverage_track_problem(STARTS, LOWER, UPPER, 2, -0.3, 0.15, 60.0)
    assert field == "flow.survey.coverage_legs" and "covers 9 m" in reason
    field, _ = sp.coverage_track_problem(STARTS, LOWER, UPPER, 1, -2.0, 0.15, 60.0)
    assert field == "flow.survey.max_goal_depth_m"


def test_the_stage_flies_the_formation_plan_unchanged_and_the_coverage_plan_per_step():
    cfg = load_scenario("pool")
    goals = flow_stage.survey_goals(cfg)
    assert goals.shape == (4, 3) and np.all(goals[:, 2] <= cfg.flow.survey.max_goal_depth_m)
    coverage = load_scenario("pool", ["flow.survey.plan=coverage"])
    per_step = flow_stage.survey_goals(coverage)
    assert per_step.shape == (coverage.flow.survey.n_steps, 4, 3)
    np.testing.assert_allclose(per_step[0], np.asarray(coverage.swarm.start_positions_m))
    lower, upper = flow_stage.operating_region(coverage)
    assert np.all(per_step[-1] >= lower) and np.all(per_step[-1] <= upper)
