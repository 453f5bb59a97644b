"""The trial rig: what trials need, built once per experiment and handed to each trial as values.

A campaign worker, ``execute``, ``plan`` and the benchmarks run trials on a :class:`TrialRig`. It builds, in
one place and in this order:

1. the task geometry (each start's natural branch, start and goal orientations, camera), at construction;
   with ``branch.file``, first the branch settled in the simulation and what the robot sees of it, which
   replaces the config's branch base, arc length and starts (:mod:`branchbench.experiment.file_branch`);
2. per start, on its first trial, a :class:`StartKit` (:func:`build_start_kit`): the safety map (one for
   the paper's straight-rest model, shared by every start; one per start with ``model.rest = "start"``), a
   planner per variant, the predictive planner's task field and wrist model, and the rest shape they
   perceive;
3. per start and branch stiffness, on first use, a compiled simulation (with ``branch.rest_shape = "start"``
   the rod is compiled at rest in that start's shape: MuJoCo's bending reference is the compiled shape).
   The simulation side (MuJoCo, the rod, the viewer topics) is imported only then: ``branchbench plan``
   builds a rig for its planners alone and never loads it (unless ``branch.file`` is set: the branch
   must be settled to be seen).

Then it hands over: a trial (:func:`~branchbench.experiment.trial.run_trial`) gets the simulation, its
variant's planner, the task and a fresh predictor as arguments, and never calls back into the rig.
"""

from __future__ import annotations

import dataclasses
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from branchbench.config import variants
from branchbench.config.experiment import ExperimentConfig
from branchbench.config.variants import Variant
from branchbench.errors import BranchbenchError, NoPlanError
from branchbench.experiment.file_branch import BranchSighting, sight_branch, sighted_config, sighted_rest
from branchbench.experiment.perception import perceive_rest
from branchbench.experiment.task import StartTask, TaskGeometry, build_task, config_at, start_task_at
from branchbench.experiment.trial_result import TrialResult, unstarted_result
from branchbench.experiment.trial_spec import TrialSpec, jittered_config, trial_streams, with_youngs_modulus
from branchbench.model.branch_model import BranchModel
from branchbench.model.force_field import ForceField
from branchbench.model.force_model import WristForceModel
from branchbench.model.safety_map import (
    SafetyMap,
    load_or_build_dense_map,
    load_or_build_safety_map,
    model_key,
)
from branchbench.model.scan import RestFit
from branchbench.planning.planner import Planner
from branchbench.planning.predictive import Predictor
from branchbench.planning.task_field import TaskField

if TYPE_CHECKING:  # the simulation side (MuJoCo, SciPy's rotations) is imported where it runs: `plan`
    # builds a rig for its planners only, and starts in a fraction of the time without it
    from branchbench.io.log_writer import TrialLog
    from branchbench.sim.results import FollowResult
    from branchbench.sim.simulation import Simulation
    from branchbench.sim.viewer import Viewer

#: Compiled simulations kept per rig (start x jittered stiffness); the oldest is dropped beyond this.
_MAX_SIMULATIONS = 12


@dataclass(frozen=True)
class StartKit:
    """What every trial from one start shares, built once by :func:`build_start_kit`.

    Attributes:
        start_task: The start: its natural branch, start and goal orientations.
        planners: A planner per variant the rig runs.
        safety_map: The zones the zone-aware planners grow in (None when no variant is zone-aware).
        wrist_model: The rest-aware wrist-force model of this start's branch.
        task_field: The predictive planner's orientation policy and predicted force (None when no variant
            predicts force).
        perceived_rest: The rest shape the planners believe, fitted to a scan (None for a straight rest
            shape that no planner uses): :func:`branchbench.experiment.perception.perceive_rest`.
    """

    start_task: StartTask
    planners: Mapping[str, Planner]
    safety_map: SafetyMap | None
    wrist_model: WristForceModel
    task_field: TaskField | None
    perceived_rest: RestFit | None = None

    def predictor(self, cfg: ExperimentConfig) -> Predictor:
        """A fresh predictive-planner state for one trial (``cfg``'s nominal EI as its prior)."""
        if self.task_field is None:
            raise ValueError("this start kit was built without a force-predicting variant")
        return Predictor(cfg, self.task_field, self.wrist_model)


def build_start_kit(
    cfg: ExperimentConfig,
    model: BranchModel,
    start_task: StartTask,
    variant_names: Sequence[str],
    shared_map: SafetyMap | None = None,
) -> StartKit:
    """Build what the trials of ``variant_names`` from one start need.

    Args:
        shared_map: The straight-rest safety map, when the model assumes a straight rest (one for every
            start); with ``model.rest = "start"`` this start's own map is built instead.
    """
    kinds = [variants.get(v) for v in variant_names]
    base = np.array(cfg.scene.branch_base_in_base_m)
    # The scan is fitted whenever the branch has a rest shape, whatever the variants: the wrist model that
    # scores a trial's model error (model_error_* columns) must not depend on which other variants run.
    scanned = _uses_rest(cfg, kinds) or cfg.branch.rest_shape == "start"
    perceived = perceive_rest(cfg, model, start_task) if scanned else None
    seen = None if perceived is None else perceived.rest_coeffs
    smap = None
    if any(k.zone_aware for k in kinds):
        smap = shared_map if cfg.model.rest != "start" else None
        if smap is None:
            rest = seen if cfg.model.rest == "start" else None
            smap = load_or_build_safety_map(
                cfg.model, cfg.branch.grasp_arc_length_m, base, model=model, rest=rest, up_in_base=_up(cfg)
            )
    planners = {
        k.name: Planner.from_config(cfg, smap if k.zone_aware else None, variant=k.name)  # type: ignore[arg-type]
        for k in kinds
    }
    wrist = WristForceModel(
        model,
        base,
        cfg.branch.grasp_arc_length_m,
        clamped=cfg.perception.grasp_assumed == "clamped",
        rest_coeffs=seen if cfg.branch.rest_shape == "start" else None,
        up_in_base=_up(cfg),
    )
    field = None
    if any(k.predicts_force for k in kinds):
        field = _task_field(cfg, model, start_task, wrist, seen)
    return StartKit(start_task, planners, smap, wrist, field, perceived)


def _up(cfg: ExperimentConfig) -> np.ndarray | None:
    """The branch's direction at its base as the model takes it (None: upright)."""
    up = cfg.scene.branch_up_in_base
    return None if up is None else np.asarray(up, dtype=float)


def _uses_rest(cfg: ExperimentConfig, kinds: Sequence[Variant]) -> bool:
    """Does a planner of ``kinds`` use the branch's rest shape (and so scan it)?"""
    zone_rest = cfg.model.rest == "start" and any(k.zone_aware for k in kinds)
    return zone_rest or any(k.predicts_force for k in kinds)


def _task_field(
    cfg: ExperimentConfig,
    model: BranchModel,
    start_task: StartTask,
    wrist: WristForceModel,
    rest: np.ndarray | None,
) -> TaskField:
    """The predicted wrist force over the workspace for a start's perceived branch (``rest``: its
    reduced coefficients), and the orientations."""
    dense = load_or_build_dense_map(model, rest=rest)
    field = ForceField(
        dense,
        model,
        np.array(cfg.scene.branch_base_in_base_m),
        cfg.branch.grasp_arc_length_m,
        cfg.sensing.threshold_mode,
        _up(cfg),
    )
    return TaskField(
        field,
        wrist,
        np.array(cfg.campaign.goal_m),
        cfg.planner.goal_radius_m,
        start_task.quat_goal_xyzw,
    )


def map_rests(
    cfg: ExperimentConfig, model: BranchModel, task: TaskGeometry, variant_names: Sequence[str]
) -> list[np.ndarray | None]:
    """The rest shapes (reduced model coefficients; None: straight) whose dense maps the trials of
    ``variant_names`` read: the zone-aware planners' safety maps and the force-predicting planners' fields."""
    kinds = [variants.get(v) for v in variant_names]
    uses = _uses_rest(cfg, kinds)
    seen = [perceive_rest(cfg, model, st).rest_coeffs for st in task.starts] if uses else []
    rests: list[np.ndarray | None] = []
    if any(k.zone_aware for k in kinds):
        rests += seen if cfg.model.rest == "start" else [None]
    if any(k.predicts_force for k in kinds):
        rests += seen
    return rests


def prebuild_dense_maps(rig: TrialRig) -> list[str]:
    """Build (or load) every dense map the rig's trials read, so that workers only read the cache; returns
    their cache keys, in order, without repeats."""
    if rig.task_error is not None:
        return []
    keys: dict[str, None] = {}
    for rest in map_rests(rig.cfg, rig.model, rig.task, rig.variant_names):
        load_or_build_dense_map(rig.model, rest=rest)
        keys[model_key(rig.cfg.model, rest)] = None
    return list(keys)


def rest_vertices_for(cfg: ExperimentConfig, start_task: StartTask) -> np.ndarray | None:
    """The rod's stress-free shape for a start (n_vertices, 3) [m]; None: a straight rod."""
    if cfg.branch.rest_shape != "start" or cfg.branch.file is not None:  # a file: compiled on its own
        return None
    from branchbench.sim.branch_rod import branch_geometry, rod_vertices_on_curve

    geo = branch_geometry(cfg.branch)
    return rod_vertices_on_curve(start_task.rest.points_in_base, geo, cfg.branch.grasp_arc_length_m)


class TrialRig:
    """Built once per config; :meth:`run` runs one trial.

    Args:
        cfg: The experiment.
        model: The geometric model of ``cfg.model`` (built when not given).
        variant_names: The variants whose planners the rig builds (default: the campaign's, and
            ``planner.variant``).
        branch_index: With ``branch.file``: the branch's 1-based index in its family (seeds its goal
            draw with ``campaign.goal_rule = "deflect"``).
    """

    def __init__(
        self,
        cfg: ExperimentConfig,
        model: BranchModel | None = None,
        variant_names: Sequence[str] | None = None,
        branch_index: int = 1,
    ) -> None:
        self.sighting: BranchSighting | None = None  # a branch file's branch as the robot sees it
        if cfg.branch.file is not None:
            self.sighting = sight_branch(cfg)
            cfg = sighted_config(cfg, self.sighting, branch_index)
        self.cfg = cfg
        self.model = model or BranchModel(cfg.model)
        names = (*cfg.campaign.variants, cfg.planner.variant) if variant_names is None else variant_names
        self.variant_names = tuple(dict.fromkeys(names))
        # A task with no natural pose (a start or the goal out of the branch's reach) is no reason to stop a
        # campaign: every trial of it is recorded with the reason (no-plan for the goal, error otherwise).
        self.task_error: BranchbenchError | None = None
        self._task: TaskGeometry | None = None
        try:
            rests = None if self.sighting is None else [sighted_rest(cfg, self.model, self.sighting)]
            self._task = build_task(cfg, self.model, rests)
        except BranchbenchError as err:
            self.task_error = err
        self._shared_map: SafetyMap | None = None
        self._kits: dict[tuple[float, ...], StartKit] = {}
        self._sims: OrderedDict[tuple[tuple[float, ...], float], Simulation] = OrderedDict()
        self._goal_loads: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # the oracle's, per start

    @property
    def task(self) -> TaskGeometry:
        """The task geometry; raises the error that made it impossible (a start or goal out of reach)."""
        if self._task is None:
            assert self.task_error is not None
            raise self.task_error
        return self._task

    def start_task(self, start: int | None = None, p_start_in_base: np.ndarray | None = None) -> StartTask:
        """The task from campaign start ``start`` (1-based), or from any start point (its own branch)."""
        if p_start_in_base is None:
            if start is None:
                raise ValueError("start_task needs a start index or a start point")
            return self.task.start(start)
        return start_task_at(self.cfg, self.model, self.task, np.asarray(p_start_in_base, dtype=float))

    def kit(self, start_task: StartTask) -> StartKit:
        """What the trials from a start share (built on the start's first trial, then reused)."""
        key = tuple(np.round(start_task.rest.p_start_in_base, 9))
        if key not in self._kits:
            cfg = config_at(self.cfg, start_task)
            shared = self._straight_map() if cfg is self.cfg else None  # another base: its own lookup
            self._kits[key] = build_start_kit(cfg, self.model, start_task, self.variant_names, shared)
        return self._kits[key]

    def _straight_map(self) -> SafetyMap | None:
        """The paper's straight-rest safety map, shared by every start (None: not needed)."""
        needed = any(variants.get(v).zone_aware for v in self.variant_names)
        if self._shared_map is None and needed and self.cfg.model.rest != "start":
            self._shared_map = load_or_build_safety_map(
                self.cfg.model,
                self.cfg.branch.grasp_arc_length_m,
                np.array(self.cfg.scene.branch_base_in_base_m),
                model=self.model,
                up_in_base=_up(self.cfg),
            )
        return self._shared_map

    def simulation(self, start_task: StartTask, cfg: ExperimentConfig | None = None) -> Simulation:
        """A compiled simulation of the branch of a start (``cfg``: a jittered copy of the rig's config)."""
        tcfg = config_at(cfg or self.cfg, start_task)
        own = self.cfg.branch.rest_shape == "start" or tcfg.scene != self.cfg.scene
        where = tuple(np.round(start_task.rest.p_start_in_base, 9)) if own else ()
        key = (where, tcfg.branch.youngs_modulus_pa)
        if key not in self._sims:
            from branchbench.sim.simulation import Simulation

            if len(self._sims) >= _MAX_SIMULATIONS:
                self._sims.popitem(last=False)
            sim = Simulation.build(tcfg, np.random.default_rng(0), rest_vertices_for(self.cfg, start_task))
            sim.attach_viewer(self._viewer(sim))
            self._sims[key] = sim
        self._sims.move_to_end(key)
        return self._sims[key]

    def _viewer(self, sim: Simulation) -> Viewer:
        """The 3D-viewer topics of this rig's trial logs: the robot, the rod, the flower, the camera."""
        from branchbench.sim.ros_scene import SceneFrames
        from branchbench.sim.viewer import Viewer

        goal = np.array(self.cfg.campaign.goal_m)
        camera = self.task.camera_in_base_m
        frames = SceneFrames.from_config(
            sim.cfg, sim.kin, camera_in_base_m=camera, camera_direction_in_base=goal - camera
        )
        return Viewer(
            frames,
            sim.scene.geometry,
            self.cfg.branch.grasp_arc_length_m,
            self.task.flower_arc_m,
            self.task.flower_normal_in_tool,
        )

    def run(self, spec: TrialSpec, log: TrialLog | None = None) -> TrialResult:
        """Run one trial of the campaign (its branch jitter drawn from the spec's seed)."""
        return self.run_detailed(spec, log)[0]

    def run_detailed(
        self, spec: TrialSpec, log: TrialLog | None = None, record_qpos_hz: float | None = None
    ) -> tuple[TrialResult, list[FollowResult], Simulation | None]:
        """:meth:`run`, also returning every follow of the trial (its traces, and qpos snapshots at
        ``record_qpos_hz`` for a video) and the simulation it ran in (None: the trial never started).

        After the trial, the planners' wrist model is scored against the simulated force along its path
        (:mod:`branchbench.experiment.model_error`: in none of the trial's times)."""
        from branchbench.experiment.model_error import model_error
        from branchbench.experiment.trial import run_trial_detailed

        if self.task_error is not None:
            outcome = "no-plan" if isinstance(self.task_error, NoPlanError) else "error"
            reason = str(self.task_error) if outcome == "no-plan" else f"{type(self.task_error).__name__}: "
            unstarted = unstarted_result(
                self.cfg, spec, outcome, reason + ("" if outcome == "no-plan" else str(self.task_error))
            )
            return unstarted, [], None
        branch_rng, _, _ = trial_streams(spec)
        start_task = self.task.start(spec.start)
        tcfg = jittered_config(config_at(self.cfg, start_task), branch_rng)
        kit = self.kit(start_task)
        sim = self.simulation(start_task, tcfg)
        predictor = kit.predictor(self.cfg) if variants.get(spec.variant).predicts_force else None
        if spec.variant not in kit.planners:
            raise ValueError(f"trial {spec.key}: this rig was built for {', '.join(self.variant_names)}")
        result, follows = run_trial_detailed(
            tcfg,
            spec,
            sim,
            kit.planners[spec.variant],
            self.task,
            log,
            record_qpos_hz=record_qpos_hz,
            predictor=predictor,
        )
        error = model_error(follows, kit.wrist_model, self.cfg.branch.bending_stiffness_n_m2)
        result = dataclasses.replace(
            result,
            model_error_median_n=error.median_n,
            model_error_p90_n=error.p90_n,
            model_error_median_pct=error.median_pct,
            model_error_p90_pct=error.p90_pct,
        )
        if not self.cfg.campaign.goal_oracle:
            return result, follows, sim
        from branchbench.experiment.goal_oracle import least_level_at

        scale = tcfg.branch.youngs_modulus_pa / self.cfg.branch.youngs_modulus_pa
        nominal, double = self.goal_forces(start_task)
        least = least_level_at(nominal, double, scale, self.cfg.sensing.threshold_mode)
        return dataclasses.replace(result, goal_least_load_n=least), follows, sim

    def goal_forces(self, start_task: StartTask) -> tuple[np.ndarray, np.ndarray]:
        """The oracle's settled forces at a start's probed goal poses, at the nominal E and twice it, each
        (k, 3) [N] (probed once per start; :mod:`branchbench.experiment.goal_oracle`)."""
        key = start_task.rest.start
        if key not in self._goal_loads:
            from branchbench.experiment.goal_oracle import settled_goal_forces

            cfg = config_at(self.cfg, start_task)
            nominal = settled_goal_forces(cfg, self.model, self.simulation(start_task), start_task)
            if cfg.branch.file is not None:  # the file's wood, never jittered: one E, one probe
                self._goal_loads[key] = (nominal, nominal)
                return self._goal_loads[key]
            double = with_youngs_modulus(cfg, 2.0 * cfg.branch.youngs_modulus_pa)
            self._goal_loads[key] = (
                nominal,
                settled_goal_forces(double, self.model, self.simulation(start_task, double), start_task),
            )
        return self._goal_loads[key]
