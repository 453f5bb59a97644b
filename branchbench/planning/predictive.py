"""The ``predictive`` planner (beyond the paper): keep the predicted wrist force under the bound, learn EI.

The paper's force-aware planner learns about force only by exceeding it. Its model already contains the
force: the multipliers of the minimum-energy problem give the tip force per unit EI. The predictive variant
plans with it:

* **Force prediction** (:class:`~branchbench.planning.task_field.TaskField`, over the branch's
  :class:`~branchbench.model.force_field.ForceField`): at every node and edge check point, the wrist force
  per EI of the branch's rest-aware model (each start's natural branch), for the gripper holding the
  branch's natural (moment-free) tangent there, rotated into the sensor frame (the per-axis bound is tested
  there), times the current EI estimate. The plan's waypoints get those natural orientations (blended from
  the current orientation over the first ``BLEND_M`` and into the goal's over the last), so the clamped
  gripper's tip angle is the one the prediction assumes.
* **EI estimated online** (:class:`~branchbench.model.stiffness.StiffnessEstimate`): from the config's EI,
  with its prior uncertainty; every executed sample is an observation of measured against predicted force
  (the prediction then uses the measured orientation, through the model's tip-angle constraint:
  :class:`~branchbench.model.force_model.WristForceModel`).
* **Planning** (:class:`~branchbench.planning.predicted_force.PredictedForceSet`): nodes and edges keep the
  predicted force level under the bound minus ``predictive.margin_n`` with EI at its upper confidence
  bound, so uncertainty makes the planner more careful. The path ends at the least-loaded point of the goal
  region; when that point itself lies inside the margin (but within the bound), the plan's limit is its
  level plus ``predictive.goal_slack_n``, never above the bound. If even the estimate's mean predicts no
  point of the goal region within the bound, the planner says so at once, with the predicted minimum. If
  only the upper bound rules the goal out, the plan is made with the mean and is provisional: after
  ``predictive.learn_replan_m`` of travel the trial replans with what the wrist has taught.
* **Replanning**: on a force stop the trial unloads and replans as force-aware does (the Eq. 8 penalty
  included), with the updated estimate.

This module holds the planner's state in one trial (:class:`Predictor`: the EI estimate and its
observation, and the plans it makes); the orientation policy and the prediction are in
:mod:`~branchbench.planning.task_field`, the predicted-force constraint in
:mod:`~branchbench.planning.predicted_force`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from branchbench.config.experiment import ExperimentConfig
from branchbench.errors import NoPlanError
from branchbench.geometry.orientation import arc_length_fractions, slerp
from branchbench.model.force_model import WristForceModel
from branchbench.model.stiffness import StiffnessEstimate, observation_weights
from branchbench.planning.feasible_sets import Intersection
from branchbench.planning.predicted_force import CoarseMap, PredictedForceSet, goal_probe
from branchbench.planning.task_field import BLEND_M, TaskField

if TYPE_CHECKING:
    from collections.abc import Sequence

    from branchbench.planning.plan import Plan
    from branchbench.planning.planner import Planner


class WristSamples(Protocol):
    """What the estimator reads of one stretch of motion (a simulated ``FollowResult`` is one)."""

    @property
    def force_t_s(self) -> np.ndarray: ...  # (m,) sample times [s]

    @property
    def force_n(self) -> np.ndarray: ...  # (m, 3) tared force, sensor frame [N]

    @property
    def executed_path_in_base(self) -> np.ndarray: ...  # (m, 3) grasp point at each sample [m]

    @property
    def tool_quat_xyzw(self) -> np.ndarray: ...  # (m, 4) tool0 orientation at each sample

    @property
    def slipped(self) -> bool: ...


#: Executed samples are observed in windows of this many (0.1 s of the 100 Hz sensor) for the EI estimate:
#: the window's mean force against the prediction at its middle sample (one solve per window; the mean takes
#: the sensor noise down by about the square root of the window).
_OBSERVE_STRIDE = 10


@dataclass(frozen=True)
class PredictivePlan:
    """A plan of the predictive planner and what it assumed."""

    plan: Plan
    ei_n_m2: float  # the EI it planned with [N m^2]
    limit_n: float  # the limit its nodes and edges keep [N] (bound minus margin, or less margin at the goal)
    provisional: bool  # planned with the estimate's mean: replan after learn_replan_m
    predicted_peak_n: float  # the largest predicted level along its waypoints [N]
    search_iterations: int = 0  # RRT* iterations of every search this plan cost (a given-up one included)


class Predictor:
    """The predictive planner's state in one trial: the force field of its branch and the EI estimate.

    Args:
        cfg: The experiment as the planner knows it (nominal EI: the branch may differ).
        field: The task field of this start's natural branch (orientation policy, predicted force).
        wrist: The rest-aware wrist-force model of the same branch (for observations).
    """

    def __init__(self, cfg: ExperimentConfig, field: TaskField, wrist: WristForceModel) -> None:
        p = cfg.predictive
        self.cfg = cfg
        self.field = field
        self.wrist = wrist
        self.estimate = StiffnessEstimate.from_prior(
            cfg.branch.bending_stiffness_n_m2, p.prior_uncertainty, p.force_sigma_n, p.force_sigma_rel
        )
        self.limit_n = cfg.sensing.threshold_n - p.margin_n  # the limit with the full margin [N]
        self.learned = False  # a provisional plan has been made (its learning stretch replans once)
        self._coarse_map: CoarseMap | None = None

    def _coarse(self, planner: Planner) -> CoarseMap:
        if self._coarse_map is None:
            self._coarse_map = CoarseMap(planner, self.field)
        return self._coarse_map

    # ------------------------------------------------------------------ learning
    def observe(self, res: WristSamples) -> None:
        """Update the EI estimate with the samples of one follow: per window of 10 samples, the mean force
        against the prediction at the window's middle pose, weighted by travel."""
        n = len(res.force_t_s) // _OBSERVE_STRIDE * _OBSERVE_STRIDE
        if not n or res.slipped:  # after a slip the gripper holds no branch: no observation
            return
        k = np.arange(_OBSERVE_STRIDE // 2, n, _OBSERVE_STRIDE)
        p, q = res.executed_path_in_base[k], res.tool_quat_xyzw[k]
        g = np.asarray(self.wrist.predict(p, q).force_in_sensor_over_EI)
        f = res.force_n[:n].reshape(-1, _OBSERVE_STRIDE, 3).mean(axis=1)
        w = observation_weights(p, self.cfg.predictive.observation_spacing_m)
        self.estimate = self.estimate.update(g, f, w)

    # ------------------------------------------------------------------ planning
    def force_set(self, planner: Planner, ei_n_m2: float, limit_n: float | None = None) -> PredictedForceSet:
        """The predicted-force set at ``ei_n_m2`` for ``planner``'s box, under ``limit_n`` (default: the
        bound minus the margin)."""
        return PredictedForceSet(
            self.field,
            planner.lo,
            planner.hi,
            planner.cfg.exit_grid_m,
            planner.variant,
            ei_n_m2=ei_n_m2,
            limit_n=self.limit_n if limit_n is None else limit_n,
            bound_n=self.cfg.sensing.threshold_n,
        )

    def limit_at(self, planner: Planner, ei_n_m2: float) -> float:
        """The plan's limit on the predicted level at ``ei_n_m2`` [N]: the bound minus the margin, or, when
        the goal region's least-loaded point lies inside the margin, that point's level plus
        ``predictive.goal_slack_n``, never above the bound."""
        bound = self.cfg.sensing.threshold_n
        least = self.least_goal_level_n(planner, ei_n_m2)
        if not least > self.limit_n:  # within the margin, or NaN (the coarse map then says why)
            return self.limit_n
        return min(bound, least + self.cfg.predictive.goal_slack_n)

    def least_goal_level_n(self, planner: Planner, ei_n_m2: float) -> float:
        """The predicted level at the least-loaded point of the goal region [N] (NaN: no solution there)."""
        probe = self._goal_probe(planner)
        levels = self.field.level_over_EI(probe) * ei_n_m2
        return float(np.nanmin(levels)) if np.isfinite(levels).any() else float("nan")

    def _goal_probe(self, planner: Planner) -> np.ndarray:
        """The goal region's probe points (within the search's margin of its edge) inside the planner's
        own feasible set (may be empty)."""
        probe = goal_probe(planner.goal_in_base, planner.cfg.goal_radius_m - planner.cfg.goal_margin_m)
        return probe[planner.feasible_set.contains_points(probe)]

    def plan(
        self,
        planner: Planner,
        p_start: np.ndarray,
        q_start: np.ndarray,
        rng: np.random.Generator,
        *,
        quat_goal_xyzw: np.ndarray,
        failed_paths: Sequence[np.ndarray] = (),
    ) -> PredictivePlan:
        """Plan (or replan, with ``failed_paths``) under the predicted bound.

        Raises:
            NoPlanError: even the estimate's lower confidence bound predicts the goal region out of bounds
                (at once, with the predicted minimum), or the search found no path.
        """
        p = self.cfg.predictive
        ucb = self.estimate.upper_n_m2(p.ucb_sigmas)
        coarse = self._coarse(planner)
        limit = self.limit_at(planner, ucb)
        spent = 0  # iterations of a search given up at the upper bound
        if coarse.no_way(p_start, ucb, limit) is None:
            try:
                args = (planner, ucb, limit, p_start, q_start, rng, quat_goal_xyzw, failed_paths, False)
                return self._plan_at(*args, max_iterations=p.ucb_max_iterations)
            except NoPlanError as err:
                spent = err.iterations  # a narrow way at the upper bound: plan with the mean instead
        ei, limit = self._provisional_ei(planner, p_start, spent)
        # Planned with less than the upper bound: provisional, once, until the wrist has taught EI.
        provisional = not self.learned
        self.learned = True
        args = (planner, ei, limit, p_start, q_start, rng, quat_goal_xyzw, failed_paths, provisional)
        try:
            pp = self._plan_at(*args)
        except NoPlanError as err:
            raise NoPlanError(str(err), iterations=spent + err.iterations) from None
        return dataclasses.replace(pp, search_iterations=pp.search_iterations + spent)

    def _provisional_ei(self, planner: Planner, p_start: np.ndarray, spent: int) -> tuple[float, float]:
        """The EI to plan with below the upper bound, and its limit: the estimate's mean, or, when the mean
        predicts the goal region out of bounds, its lower confidence bound (``predictive.ucb_sigmas`` below
        the mean). Refuses only when even the lower bound predicts every pose of the goal region over the
        bound: then the stiffness is surely too high (issue 16, item 8).

        Raises:
            NoPlanError: the lower confidence bound predicts the goal region out of bounds.
        """
        coarse, sigmas = self._coarse(planner), self.cfg.predictive.ucb_sigmas
        why: str | None = None
        for ei in (self.estimate.mean_n_m2, self.estimate.lower_n_m2(sigmas)):
            limit = self.limit_at(planner, ei)
            why = coarse.no_way(p_start, ei, limit)
            if why is None:
                return ei, limit
        raise NoPlanError(
            f"no plan (predictive): {why} (EI {ei:.2f} N m^2, {sigmas:g} sigma below its estimate "
            f"{self.estimate.mean_n_m2:.2f})",
            iterations=spent,
        )

    def _plan_at(
        self,
        planner: Planner,
        ei: float,
        limit_n: float,
        p_start: np.ndarray,
        q_start: np.ndarray,
        rng: np.random.Generator,
        q_goal: np.ndarray,
        failed_paths: Sequence[np.ndarray],
        provisional: bool,
        max_iterations: int | None = None,
    ) -> PredictivePlan:
        force_set = self.force_set(planner, ei, limit_n)
        feasible = Intersection(planner.feasible_set, force_set)
        target = self.least_loaded_goal_point(planner, force_set)
        kwargs = {
            "quat_goal_xyzw": q_goal,
            "feasible_set": feasible,
            "finish_at": target,
            "orientations": self.orientations,
            "max_iterations": max_iterations,
        }
        if failed_paths:
            plan = planner.replan(_Pose(p_start, q_start), failed_paths, rng, **kwargs)  # type: ignore[arg-type]
        else:
            plan = planner.plan(p_start, q_start, rng, **kwargs)  # type: ignore[arg-type]
        peak = float(np.nanmax(force_set.levels_n(np.asarray(plan.p_grasp_in_base))))
        return PredictivePlan(plan, ei, limit_n, provisional, peak, plan.iterations)

    def least_loaded_goal_point(self, planner: Planner, force_set: PredictedForceSet) -> np.ndarray:
        """The point of the goal region (within the search's margin of its edge) predicted least loaded."""
        probe = self._goal_probe(planner)
        if not len(probe):
            return planner.goal_in_base
        levels = force_set.levels_n(probe)
        return probe[int(np.nanargmin(levels))] if np.isfinite(levels).any() else planner.goal_in_base

    def orientations(self, waypoints: np.ndarray, q_start: np.ndarray, q_goal: np.ndarray) -> np.ndarray:
        """The policy's orientation at each waypoint (:class:`TaskField`), blended from ``q_start`` (where
        the arm is) over the first ``BLEND_M`` of the path (n, 4); ``q_goal`` is the policy's own."""
        w = np.asarray(waypoints, dtype=float)
        policy = self.field.orientations_at(w)
        s = arc_length_fractions(w) * _path_length(w)
        out = np.array(
            [slerp(q_start, q, si / BLEND_M) if si < BLEND_M else q for q, si in zip(policy, s, strict=True)]
        )
        out[0] = q_start
        return out


@dataclass(frozen=True)
class _Pose:
    """The grasp pose a replan starts from."""

    p_grasp_in_base: np.ndarray
    quat_xyzw: np.ndarray


def _path_length(w: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(w, axis=0), axis=1).sum()) if len(w) > 1 else 0.0
