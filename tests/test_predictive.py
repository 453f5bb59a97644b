"""The predictive planner: its force prediction against the simulation, the online EI estimate, plans that
keep the predicted bound, and the immediate no-plan."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from branchbench.config.experiment import ExperimentConfig
from branchbench.config.load import load_config
from branchbench.config.overrides import with_overrides
from branchbench.errors import NoPlanError
from branchbench.experiment.rig import TrialRig
from branchbench.experiment.trial import run_trial_detailed
from branchbench.experiment.trial_spec import TrialSpec, trial_seed
from branchbench.model.stiffness import StiffnessEstimate, observation_weights
from branchbench.planning.planner import edge_check_points
from branchbench.planning.predictive import Predictor


@pytest.fixture(scope="module")
def cfg(tmp_path_factory: pytest.TempPathFactory) -> ExperimentConfig:
    cache = tmp_path_factory.mktemp("cache")
    return with_overrides(load_config("configs/paper.toml"), {"model.cache_dir": str(cache)})


@pytest.fixture(scope="module")
def rig(cfg: ExperimentConfig) -> TrialRig:
    return TrialRig(cfg)


def test_estimate_is_the_weighted_least_squares_posterior() -> None:
    """Closed form: with the prior's weight negligible, the posterior mean is sum w g.f / sum w |g|^2."""
    rng = np.random.default_rng(0)
    g = rng.normal(size=(50, 3))
    f = 7.0 * g + rng.normal(scale=0.01, size=(50, 3))
    est = StiffnessEstimate.from_prior(1.0, 1e6, 0.01, 0.0).update(g, f)  # a flat prior
    assert est.mean_n_m2 == pytest.approx(float((g * f).sum() / (g * g).sum()), rel=1e-9)
    assert est.std_n_m2 == pytest.approx(0.01 / np.sqrt((g * g).sum()), rel=1e-6)
    # No data: the prior itself; more data only shrinks the interval.
    prior = StiffnessEstimate.from_prior(5.0, 0.5, 0.3, 0.05)
    assert prior.mean_n_m2 == 5.0 and prior.std_n_m2 == pytest.approx(2.5)
    more = prior.update(g, 5.0 * g)
    assert more.std_n_m2 < prior.std_n_m2 and more.upper_n_m2(2.0) < prior.upper_n_m2(2.0)
    # Weight grows with travel, not with the sample rate.
    path = np.linspace([0, 0, 0], [0.05, 0, 0], 11)
    assert observation_weights(path, 0.005).sum() == pytest.approx(10.0)


def test_predicted_force_matches_the_simulation(rig: TrialRig) -> None:
    """The predictive planner's prediction (its orientation policy, the rest-aware model, the true EI)
    against the simulated sensor along the paths it executes: within 10 % or 3 N (issue 9)."""
    cfg = rig.cfg
    EI = cfg.branch.bending_stiffness_n_m2
    errs, tols = [], []
    for start in (1, 3, 5):
        st = rig.task.start(start)
        spec = TrialSpec("predictive", start, 1, trial_seed(7001, start, 1))  # not a campaign seed
        res, follows = run_trial_detailed(
            cfg,
            spec,
            rig.simulation(st),
            rig.kit(st).planners["predictive"],
            rig.task,
            predictor=rig.kit(st).predictor(rig.cfg),
        )
        assert res.outcome == "success", res.reason
        field = rig.kit(st).task_field
        wrist = rig.kit(st).wrist_model
        for f in follows:
            k = np.arange(0, len(f.force_t_s), 20)
            p, q = f.executed_path_in_base[k], f.tool_quat_xyzw[k]
            predicted = np.asarray(wrist.predict(p, q).force_in_sensor_over_EI) * EI
            policy = field.level_over_EI(p) * EI
            measured = f.force_n[k]
            errs.append(np.abs(predicted - measured))
            tols.append(np.maximum(3.0, 0.1 * np.abs(measured)))
            # The planner's own level (its policy's orientation) and the exact one agree (the servo tracks
            # the planned orientation; the blend grid is 1.5 cm).
            assert np.nanmax(np.abs(policy - np.abs(predicted).max(axis=1))) < 3.0
    err, tol = np.concatenate(errs), np.concatenate(tols)
    # Per axis and sample; 95 %: the few samples just after a stop or a servo jerk carry dynamics.
    assert (err <= tol).mean() >= 0.95, float(err.max())


def _estimate_along(nominal: TrialRig, branch: TrialRig, start: int, length_m: float) -> tuple[float, float]:
    """The planner's estimate (mean, std) [N m^2] after moving ``length_m`` straight towards the goal."""
    st = nominal.task.start(start)
    sim = branch.simulation(branch.task.start(start))
    sim.reset_to_start(st.rest.p_start_in_base, st.rest.quat_start_xyzw, rng=np.random.default_rng(3))
    pred = nominal.kit(st).predictor(nominal.cfg)
    d = np.array(nominal.cfg.campaign.goal_m) - st.rest.p_start_in_base
    path = st.rest.p_start_in_base + np.linspace(0.0, length_m, round(length_m / 0.01) + 1)[
        :, None
    ] * d / np.linalg.norm(d)
    quats = pred.orientations(path, st.rest.quat_start_xyzw, st.quat_goal_xyzw)
    pred.observe(sim.follow(path, quats, time_limit_s=30.0))
    return pred.estimate.mean_n_m2, pred.estimate.std_n_m2


def test_estimator_learns_a_branch_30_percent_stiffer(cfg: ExperimentConfig) -> None:
    """Nominal EI in the planner, the branch 30 % stiffer: after the first 5 cm of motion the estimate is
    within 5 % of the simulated branch's EI (issue 9) at every start.

    The simulated branch's EI is measured, not assumed: it is the estimate after 20 cm (7-11 N of load,
    posterior std 2 %). The planner knows the branch only from its 3 mm scan (perception.noise_m) and its
    gripper's tangent; it comes out 1-1.5 % above E I (the chain rod's discretisation and the scan's
    misfit). Against E I itself it is held to 10 %, the fidelity tolerance (test_fidelity). Without the
    gripper's tangent in the scan's fit, start 1 read 17 % low: the fit's tangent error is a load at rest.
    """
    true = with_overrides(cfg, {"branch.youngs_modulus_pa": 1.3 * cfg.branch.youngs_modulus_pa})
    nominal, branch = TrialRig(cfg), TrialRig(true)
    EI_true = true.branch.bending_stiffness_n_m2
    for start in range(1, 6):
        early, early_std = _estimate_along(nominal, branch, start, 0.05)
        sim_EI, sim_std = _estimate_along(nominal, branch, start, 0.20)
        assert sim_std < 0.03 * sim_EI and abs(sim_EI / EI_true - 1.0) < 0.10, (start, sim_EI / EI_true)
        assert abs(early / sim_EI - 1.0) <= 0.05, (start, early / sim_EI)
        # The stated confidence covers the error (2 sigma).
        assert abs(early - sim_EI) <= 2.0 * early_std, (start, early, early_std)


def test_every_node_and_edge_keeps_the_predicted_bound(rig: TrialRig) -> None:
    for start in (2, 5):
        st = rig.task.start(start)
        planner, pred = rig.kit(st).planners["predictive"], rig.kit(st).predictor(rig.cfg)
        for seed in (11, 12):
            pp = pred.plan(planner, st.rest.p_start_in_base, st.rest.quat_start_xyzw,
                           np.random.default_rng(seed), quat_goal_xyzw=st.quat_goal_xyzw)  # fmt: skip
            force_set = pred.force_set(planner, pp.ei_n_m2, pp.limit_n)
            plan = pp.plan
            nodes = plan.path_nodes_in_base
            edges = [edge_check_points(a, b, planner.cfg) for a, b in zip(nodes[:-1], nodes[1:], strict=True)]
            checked = np.vstack([plan.tree_in_base, plan.p_grasp_in_base, *edges])
            levels = force_set.levels_n(checked)
            # Every tree node and every check point: predicted level <= bound - margin (1e-9 N: rounding
            # between the planner's scalar test and this vectorised one).
            assert np.all(levels <= pp.limit_n + 1e-9), float(np.nanmax(levels))
            assert pp.predicted_peak_n <= pp.limit_n + 1e-9
            assert pred.limit_n <= pp.limit_n <= rig.cfg.sensing.threshold_n
            # It ends at the predicted least-loaded point of the goal region.
            target = pred.least_loaded_goal_point(planner, force_set)
            assert np.linalg.norm(plan.p_grasp_in_base[-1] - target) < 1e-9


def _believing(rig: TrialRig, start: int, ei_n_m2: float, std_n_m2: float) -> tuple[Predictor, Any, Any]:
    """A predictor of ``start`` whose estimate of EI is N(ei, std^2), as if learned."""
    st = rig.task.start(start)
    kit = rig.kit(st)
    pred = kit.predictor(rig.cfg)
    pred.estimate = StiffnessEstimate(ei_n_m2, std_n_m2, pred.estimate.sigma_abs_n, pred.estimate.sigma_rel)
    return pred, kit.planners["predictive"], st


def _ei_at_bound(rig: TrialRig, start: int) -> float:
    """The EI at which the model's least-loaded pose of the goal region carries exactly the bound [N m^2]."""
    pred, planner, _ = _believing(rig, start, 1.0, 1.0)
    return rig.cfg.sensing.threshold_n / pred.least_goal_level_n(planner, 1.0)  # levels are linear in EI


def test_a_goal_surely_over_the_bound_is_refused_at_once(rig: TrialRig) -> None:
    """Even the lower confidence bound (ucb_sigmas below the mean) predicts the goal region over the bound:
    refused before any search (issue 16, item 8)."""
    k = rig.cfg.predictive.ucb_sigmas
    ei = 2.0 * _ei_at_bound(rig, 3)
    pred, planner, st = _believing(rig, 3, ei, 0.1 * ei)
    assert pred.estimate.lower_n_m2(k) > 1.5 * _ei_at_bound(rig, 3)
    with pytest.raises(
        NoPlanError, match=r"predicts no pose of the goal region within 40.0 N: at least \d+"
    ) as err:
        pred.plan(planner, st.rest.p_start_in_base, st.rest.quat_start_xyzw, np.random.default_rng(0),
                  quat_goal_xyzw=st.quat_goal_xyzw)  # fmt: skip
    assert err.value.iterations == 0  # decided on the precomputed map, not by a search


def test_a_goal_over_the_bound_only_at_the_mean_is_planned_provisionally(rig: TrialRig) -> None:
    """The mean predicts the goal region over the bound, the lower confidence bound does not: the planner
    plans provisionally at the lower bound, to learn (issue 16, item 8; before, it refused on the mean)."""
    k = rig.cfg.predictive.ucb_sigmas
    at_bound = _ei_at_bound(rig, 3)
    ei = 1.2 * at_bound
    pred, planner, st = _believing(rig, 3, ei, 0.25 * ei)
    lower = pred.estimate.lower_n_m2(k)
    assert lower < 0.7 * at_bound
    pp = pred.plan(planner, st.rest.p_start_in_base, st.rest.quat_start_xyzw, np.random.default_rng(0),
                   quat_goal_xyzw=st.quat_goal_xyzw)  # fmt: skip
    assert pp.provisional and pp.ei_n_m2 == pytest.approx(lower)
    assert pp.predicted_peak_n <= rig.cfg.sensing.threshold_n + 1e-9
