"""The sideways goal of a branch file (branchbench/experiment/goal_rule.py): its distance, its direction and
its shortening are the stated rule's."""

from __future__ import annotations

import math

import numpy as np
import pytest

from branchbench.experiment.goal_rule import SHORTENING, deflection_goal, goal_rng


def test_deflection_goal_is_sideways_and_drawn_back_by_the_cantilever_shortening() -> None:
    base, p = np.array([1.2, 0.1, 0.0]), np.array([0.5, 0.0, 0.3])
    ell = float(np.linalg.norm(p - base))
    g = deflection_goal(base, p, (0.3, 0.6), 1.0, goal_rng(7, 3))
    a = (p - base) / ell
    offset = g.goal_in_base_m - p
    assert 0.3 <= g.drawn_distance_m <= 0.6 and g.deflection_m == g.drawn_distance_m
    back = -offset @ a
    assert back == pytest.approx(SHORTENING * g.deflection_m**2 / ell, rel=1e-12)  # the rule, rounding
    side = offset + back * a
    assert float(np.linalg.norm(side)) == pytest.approx(g.deflection_m, rel=1e-12)
    assert side[2] == pytest.approx(0.0, abs=1e-12)  # horizontal
    other = p - side - back * a  # the other sense is farther from the robot's base axis
    assert math.hypot(*g.goal_in_base_m[:2]) <= math.hypot(*other[:2])


def test_short_branch_is_deflected_at_most_its_cap_and_draws_are_seeded() -> None:
    base, p = np.array([0.8, 0.0, 0.2]), np.array([0.5, 0.0, 0.3])
    ell = float(np.linalg.norm(p - base))
    g = deflection_goal(base, p, (0.3, 0.6), 0.5, goal_rng(1, 1))
    assert g.deflection_m == pytest.approx(0.5 * ell) and g.drawn_distance_m > g.deflection_m
    again = deflection_goal(base, p, (0.3, 0.6), 0.5, goal_rng(1, 1))
    assert again.goal_in_base_m.tolist() == g.goal_in_base_m.tolist()
    other = deflection_goal(base, p, (0.3, 0.6), 0.5, goal_rng(1, 2))
    assert other.drawn_distance_m != g.drawn_distance_m


def test_grasp_point_above_its_base_has_no_sideways_direction() -> None:
    with pytest.raises(ValueError, match="straight above"):
        deflection_goal(np.zeros(3), np.array([0.0, 0.0, 0.5]), (0.3, 0.6), 0.5, goal_rng(0, 1))
