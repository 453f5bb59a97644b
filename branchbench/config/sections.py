"""Typed, validated experiment configuration: one section per stage (scene, branch, model, safety map,
planner, servo, sensing, predictive, task, campaign).

One TOML file describes a whole experiment. Every section is a frozen pydantic model with
``extra="forbid"`` (:class:`~branchbench.config.section_base.Section`), so a misspelt key is an error rather
than a silently ignored value. Units are in each field's description (and in the field name where it carries
one: ``_m``, ``_s``, ``_n``, ``_pa``).

Where a config comes from (:func:`~branchbench.config.load.load_config`): ``paper`` (a word: no ``/``, no
``.toml``) is a config shipped with the package (:mod:`branchbench.config.packaged`); anything else is a
path. A file may start with ``extends = "other.toml"``: a path relative to the file itself, or a packaged
config's name (``extends = "paper"``); its tables are merged over the other config's, key by key.

**Paths inside a config** (:data:`~branchbench.config.overrides.PATH_FIELDS`: ``branch.file``,
``model.cache_dir``, ``safety_map.out_dir``, ``campaign.out_dir``) are relative to the **working directory**
of the command, like ``--out`` and every other path on the command line; they are kept as written, so a config
(and the ``run.json`` that records it) means the same on any machine. The rule is the same for a packaged
config, a file in ``configs/`` and a ``--set``: ``branchbench run-trials --config paper`` run from ``~/exp``
writes ``~/exp/results/paper``. ``model.cache_dir`` is unset by default: every command then caches in the user
cache (:mod:`branchbench.io.user_cache`: ``$BRANCHBENCH_CACHE_DIR``, else the platform's user cache
directory), the one place outside the output directory that is written.

Command-line flags and ``--set KEY=VALUE`` are applied by :mod:`branchbench.config.overrides`
(``with_overrides``, ``apply_sets``; ``parse_set`` reads one, with several values for a sweep); both
re-validate.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, model_validator

from branchbench.config.section_base import Quat, Section, VariantName, Vec3

MAX_EXIT_GRID_POINTS = 5_000_000
"""Upper bound on the planner's feasible-point grid (workspace box / ``exit_grid_m``), ~120 MB of points."""


#: The variants a campaign runs by default: the paper's three and the predictive one, paired on seeds.
VARIANTS: tuple[str, ...] = ("baseline", "informed", "force-aware", "predictive")


class ModelConfig(Section):
    """The geometric (minimum bending energy) branch model."""

    fourier_order: int = Field(4, ge=0, le=12, description="Highest Fourier order n of the basis.")
    basis: Literal["paper+s2", "paper"] = Field(
        "paper+s2",
        description="'paper' is the paper's basis (1, s, sin/cos(2 pi i s/L)); 'paper+s2' adds an s^2 term, "
        "which lets theta'(0) differ from theta'(L) (a moment-free tip) and makes the tip force exact.",
    )
    tip_angle_rad: float | None = Field(
        None, description="Fixed tip angle theta(L) [rad]; omit for a free tip (zero moment at the grasp)."
    )
    rest: Literal["straight", "start"] = Field(
        "straight",
        description="Stress-free shape the model assumes: 'straight' (the paper's model, energy 1/2 int EI "
        "theta'^2) or 'start' (the branch's true rest shape at the trial's start, energy 1/2 int EI "
        "(theta' - kappa_0)^2; zones and maps then differ per start).",
    )
    quadrature_points: int = Field(32, ge=8, le=400, description="Gauss-Legendre nodes for the integrals.")
    curve_points: int = Field(64, ge=8, le=1000, description="Samples K along the returned curve.")
    zone_tolerance: float = Field(
        1e-3, ge=0, description="Height tolerance for 'above the tip', as a fraction of L."
    )
    dense_r_cells: int = Field(71, ge=4, le=1000, description="Dense map cells along r/L in [0, 1].")
    dense_z_cells: int = Field(141, ge=4, le=2000, description="Dense map cells along z/L in [-1, 1].")
    cache_dir: Path | None = Field(
        None,
        description="Directory of the dense-map and compiled-solver cache. Unset: the user cache, shared by "
        "every command ($BRANCHBENCH_CACHE_DIR, else the platform's, e.g. ~/.cache/branchbench).",
    )


class SafetyMapConfig(Section):
    """The sampled safety map of the paper's Fig. 4."""

    samples: int = Field(200, ge=1, le=1_000_000, description="Random end-points in the X-Z box of +-L.")
    seed: int = Field(0, ge=0, lt=2**63, description="Seed of the end-point sampler.")
    out_dir: Path = Field(Path("results/safety-map"), description="Output directory.")


class PlannerConfig(Section):
    """Task-space RRT* over the grasp point position."""

    variant: VariantName = Field("force-aware", description="Planner variant.")
    step_m: float = Field(0.05, ge=1e-3, le=1.0, description="Steer step dq [m].")
    neighbour_radius_m: float = Field(0.1, gt=0, description="Choose-parent / rewire radius r [m].")
    goal_radius_m: float = Field(0.05, gt=0, description="Goal region radius R [m].")
    edge_resolution_m: float = Field(0.01, ge=1e-4, description="Edge validity check spacing [m] (< step).")
    max_iterations: int = Field(10_000, ge=1, le=1_000_000, description="RRT* iteration budget.")
    refine_iterations: int = Field(
        0,
        ge=0,
        le=1_000_000,
        description="Iterations to keep refining after the first solution (0: return it).",
    )
    refine_time_s: float = Field(
        0.0, ge=0, le=3600, description="Wall time to keep refining after first solution [s]."
    )
    goal_bias: float = Field(0.05, ge=0, le=1, description="Probability of sampling the goal.")
    workspace_min_m: Vec3 = Field((0.2, -0.7, 0.0), description="Sampling box lower corner, base frame [m].")
    workspace_max_m: Vec3 = Field((1.0, 0.5, 0.9), description="Sampling box upper corner, base frame [m].")
    penalty_radius_m: float = Field(0.1, gt=0, description="Penalty radius r' around failed paths [m].")
    penalty_epsilon_m: float = Field(0.01, gt=0, description="Penalty epsilon [m] (c = 1/(d + eps)).")
    penalty_weight_m2: float = Field(
        1.0,
        ge=0,
        description="Weight w of the Eq. 8 penalty in a node's cost, c = w / (d + eps) [m^2, so c is in "
        "metres of path]. 1: the paper's code, which adds 1/(d + eps) to a length (README, calibration).",
    )
    waypoint_spacing_m: float = Field(0.02, ge=1e-3, description="Resampled waypoint spacing of a plan [m].")
    max_time_s: float | None = Field(
        None,
        gt=0,
        le=3600,
        description="Wall-time budget of one search [s]; omit for iterations only (deterministic).",
    )
    replan_refine_iterations: int | None = Field(
        None,
        ge=0,
        le=1_000_000,
        description="refine_iterations for force-aware replans (omit: refine_iterations). The penalty "
        "acts through choose-parent and rewiring, so refining lets it move the new path further away.",
    )
    goal_margin_m: float = Field(
        0.005,
        ge=0,
        description="The search accepts goal nodes within goal_radius_m - goal_margin_m [m], so that the "
        "servo's final tolerance cannot carry the grasp point out of the goal region.",
    )
    finish_at_goal_center: bool = Field(
        False,
        description="Append the goal centre to the path when the straight segment from the first node in the "
        "goal region to it is feasible. False (default): the path ends at its first node inside the region, "
        "as the paper's code ends it.",
    )
    exit_grid_m: float = Field(
        0.02,
        ge=2e-3,
        description="Spacing of the feasible-point grid that measures how far an infeasible "
        "(caution/risky) start is from the safe zone, for leaving it downhill [m].",
    )

    @model_validator(mode="after")
    def _check(self) -> PlannerConfig:
        if any(lo >= hi for lo, hi in zip(self.workspace_min_m, self.workspace_max_m, strict=True)):
            raise ValueError("workspace_min_m must be below workspace_max_m on every axis")
        if self.goal_margin_m >= self.goal_radius_m:
            raise ValueError("goal_margin_m must be smaller than goal_radius_m")
        if self.edge_resolution_m > self.step_m:
            raise ValueError("edge_resolution_m must not exceed step_m")
        n_grid = 1.0
        for lo, hi in zip(self.workspace_min_m, self.workspace_max_m, strict=True):
            n_grid *= (hi - lo) / self.exit_grid_m + 1.0
        if n_grid > MAX_EXIT_GRID_POINTS:
            raise ValueError(
                f"exit_grid_m {self.exit_grid_m} m gives {n_grid:.3g} grid points over the workspace box "
                f"(at most {MAX_EXIT_GRID_POINTS:,}); use a coarser grid or a smaller box"
            )
        return self


class ServoConfig(Section):
    """Pose servo q_dot = J+ kp e."""

    rate_hz: float = Field(
        125.0, gt=0, le=2000, description="Control rate [Hz] (125 Hz: the UR5 CB3 controller's servo rate)."
    )
    kp: float = Field(4.0, gt=0, description="Pose error gain [1/s].")
    damping: float = Field(1e-3, ge=0, description="Damped pseudo-inverse lambda^2 [-].")
    max_joint_speed_rad_s: float = Field(1.0, gt=0, description="Joint speed limit [rad/s].")
    max_tool_speed_m_s: float = Field(0.05, gt=0, description="End-effector linear speed limit [m/s].")
    max_tool_angular_speed_rad_s: float = Field(
        0.5, gt=0, description="End-effector angular speed limit [rad/s]."
    )
    max_tracking_error_rad: float = Field(
        0.05, gt=0, description="Anti-windup: joint command stays within this of the measured joints [rad]."
    )
    stuck_progress_m: float = Field(
        0.001, gt=0, description="Error decrease that counts as progress towards a waypoint [m]."
    )
    position_tolerance_m: float = Field(0.01, gt=0, description="Waypoint reached: position error [m].")
    orientation_tolerance_rad: float = Field(0.05, gt=0, description="Waypoint reached: angle error [rad].")
    final_position_tolerance_m: float = Field(
        0.002, gt=0, description="Last waypoint reached: position error [m] (converged, not passed)."
    )
    final_orientation_tolerance_rad: float = Field(
        0.01, gt=0, description="Last waypoint reached: angle error [rad]."
    )
    waypoint_timeout_s: float = Field(10.0, gt=0, description="Give up on one waypoint after this [s].")
    stuck_time_s: float = Field(2.0, gt=0, description="No progress for this long means stuck [s].")


class SensingConfig(Section):
    """Wrist force/torque sensing (a Robotiq FT300-like sensor)."""

    threshold_n: float = Field(40.0, gt=0, description="Force bound that triggers replanning [N].")
    threshold_mode: Literal["per_axis", "norm"] = Field(
        "per_axis", description="'per_axis': any |F_i| > bound (the paper's -40..40 N); 'norm': |F| > bound."
    )
    noise_std_n: float = Field(0.3, ge=0, description="Gaussian force noise standard deviation [N].")
    torque_noise_std_nm: float = Field(
        0.005, ge=0, description="Gaussian torque noise standard deviation [N m] (FT300 datasheet order)."
    )
    filter_cutoff_hz: float = Field(20.0, gt=0, description="First-order low-pass cutoff [Hz].")
    rate_hz: float = Field(100.0, gt=0, le=10_000, description="Sensor sample rate [Hz] (FT300: 100 Hz).")
    tare: bool = Field(
        True,
        description="Tare the sensor after the start settle (the real FT300 is biased after grasping). "
        "Off: readings include the start preload, so the bound tests the absolute load on the branch.",
    )
    rearm_margin_n: float = Field(
        5.0,
        ge=0,
        description="After a replan the force stop re-arms once the force is back under the bound; until "
        "then it trips if the force exceeds the level of the last stop by this much [N].",
    )
    unload_retreat_m: float = Field(
        0.03,
        ge=0,
        description="After a force stop the grasp point first retreats, in steps along minus the measured "
        "force (the direction that unloads an elastic branch), orientation held, until the force level is "
        "unload_margin_n under the bound or this distance is covered; then the replan starts there [m]. "
        "0: replan at once from where the force stopped.",
    )
    unload_step_m: float = Field(
        0.005,
        gt=0,
        description="Length of one retreat step [m]; the direction is re-measured after each (a nearly "
        "straight branch is stiff along its axis, so long blind steps could load it the other way).",
    )
    unload_margin_n: float = Field(
        5.0, ge=0, description="The retreat ends once the force level is this far under the bound [N]."
    )


class PredictiveConfig(Section):
    """The ``predictive`` planner (beyond the paper): predicted wrist force, EI learned from the wrist."""

    margin_n: float = Field(
        5.0, ge=0, description="Nodes and edges keep the predicted force level this far under the bound [N]."
    )
    goal_slack_n: float = Field(
        1.0,
        ge=0,
        description="When the least-loaded goal point is predicted inside the margin (but within the bound), "
        "the plan's limit is that point's level plus this, capped at the bound: the margin gives way at "
        "the goal, the bound never does [N].",
    )
    prior_uncertainty: float = Field(
        0.5,
        gt=0,
        le=10,
        description="Uncertainty of the config's EI before any measurement: one standard deviation, as a "
        "fraction of EI (0.5: +-50 %).",
    )
    ucb_sigmas: float = Field(
        2.0, ge=0, le=10, description="The planner assumes EI = mean + this many standard deviations [-]."
    )
    force_sigma_n: float = Field(
        0.3, gt=0, description="Absolute error of one force observation (the filtered sensor noise) [N]."
    )
    force_sigma_rel: float = Field(
        0.05,
        ge=0,
        le=1,
        description="Relative error of one force observation: what separates the planar model from the "
        "branch, as a fraction of the force [-].",
    )
    observation_spacing_m: float = Field(
        0.005,
        gt=0,
        description="Travel that makes one independent force observation: the model's error is smooth "
        "along a path, so information grows with distance, not with the sample rate [m].",
    )
    ucb_max_iterations: int = Field(
        1500,
        ge=1,
        le=1_000_000,
        description="Iteration budget of a search at the upper bound of EI; when it finds nothing the "
        "planner plans with the estimate's mean (a provisional plan) [-].",
    )
    learn_replan_m: float = Field(
        0.05,
        gt=0,
        description="When the first plan could only be made with the estimate's mean (the upper bound left "
        "no feasible goal pose), replan after this much travel, with what the wrist has taught [m].",
    )


class TaskConfig(Section):
    """The paper's task: turn a flower on the branch towards a camera on another arm (section V-A)."""

    flower_arc_m: float = Field(
        0.08, ge=0, description="Arc length from the grasp point to the flower, towards the free tip [m]."
    )
    flower_normal_in_tool: Vec3 = Field(
        (0.0, 0.0, 1.0),
        description="Direction the flower faces, in the gripper (tool0) frame of the grasp [-]: +z is the "
        "gripper's approach, so the flower faces away from the manipulating arm.",
    )
    camera_m: Vec3 | None = Field(
        None,
        description="Camera position, base frame [m]; omit to place it where the flowers of the five natural "
        "(moment-free) goal poses face it together, camera_distance_m from them (README).",
    )
    camera_distance_m: float = Field(
        0.5, gt=0, description="Distance of the placed camera from the mean flower position at the goal [m]."
    )
    flower_turn_deg: float = Field(
        20.0,
        ge=0,
        le=90,
        description="How far the placed camera is turned, about the vertical through the mean flower, from "
        "where the flowers of the natural goal poses face [deg]: at the goal the gripper turns the flower "
        "this much from the branch's natural orientation (by rolling, bending or both: the smallest "
        "rotation), so the task costs twist and load.",
    )

    @model_validator(mode="after")
    def _check(self) -> TaskConfig:
        if sum(c * c for c in self.flower_normal_in_tool) < 1e-12:
            raise ValueError("flower_normal_in_tool must not be zero")
        return self


class PerceptionConfig(Section):
    """What the planners see of the branch: a scan of its rest centreline, never the simulated rod."""

    noise_m: float = Field(
        0.003,
        ge=0,
        le=0.1,
        description="Standard deviation of each scanned centreline point [m] (an RGB-D camera at about 1 m).",
    )
    spacing_m: float = Field(
        0.02, ge=1e-3, le=0.5, description="Spacing of the scanned points along the centreline [m]."
    )
    base_span_m: float = Field(
        0.10,
        gt=0,
        description="With a branch file: the length of scan from the base whose direction is taken as the "
        "branch's at its base (scene.branch_up_in_base), where the model is clamped [m].",
    )
    grasp_assumed: Literal["clamped", "ball"] = Field(
        "clamped",
        description="The grasp the planners' force models assume (the robot's gripper design), whatever "
        "branch.grasp simulates.",
    )


class CampaignConfig(Section):
    """The paper's trial campaign (section V-C)."""

    goal_m: Vec3 = Field((0.45, -0.43, 0.36), description="Common goal of the grasp point, base frame [m].")
    starts_m: list[Vec3] = Field(
        default_factory=lambda: [
            (0.66, 0.046, 0.52),
            (0.65, 0.07, 0.62),
            (0.81, -0.007, 0.4),
            (0.63, 0.12, 0.58),
            (0.62, 0.15, 0.43),
        ],
        min_length=1,
        description="Start positions of the grasp point, base frame [m] (Table I).",
    )
    start_quat_xyzw: Quat | None = Field(
        None,
        description="Gripper (tool0) orientation at every start; omit for the grasp frame of the branch's "
        "tangent at each start (README: grasp convention).",
    )
    goal_quat_xyzw: Quat | None = Field(
        None,
        description="Gripper (tool0) orientation at the goal; omit for the orientation nearest the branch's "
        "natural one that points the flower at the camera, per start (README).",
    )
    trials_per_start: int = Field(10, ge=1, le=100_000, description="Trials per start.")
    variants: list[VariantName] = Field(
        default_factory=lambda: list(VARIANTS), min_length=1, description="Planner variants to run."
    )
    time_limit_s: float = Field(
        400.0,
        gt=0,
        le=86_400,
        description="Trial time limit [s]: simulated motion plus planning compute (the real robot waited "
        "for its planner), the compute counted as planning_time_per_iteration_s per RRT* iteration so that "
        "the same inputs give the same rows on any machine, busy or not.",
    )
    planning_time_per_iteration_s: float = Field(
        2.5e-4,
        ge=0,
        le=1.0,
        description="Planning compute that the time limit counts per RRT* iteration [s] (every search of a "
        "plan, a given-up one included): the median CPU time per iteration of 60 first plans from the five "
        "starts on the developers' machine (README, Trials). The wall time is recorded apart "
        "(planning_time_s).",
    )
    stop_on_entry: bool = Field(
        False,
        description="Stop the arm the moment the grasp point enters the goal region and call that a "
        "success (an earlier, wrong reading of the paper's rule). False, the paper's: every plan is followed "
        "to its last waypoint, and the trial succeeds when the settled grasp point ends within R of the "
        "goal, the branch held, within the time limit.",
    )
    goal_rule: Literal["fixed", "deflect"] = Field(
        "fixed",
        description="Where the goal is: 'fixed' (goal_m, the paper's) or 'deflect', with a branch file or "
        "family: the rest grasp point deflected sideways by a distance drawn in goal_distance_m, and drawn "
        "back by a cantilever's shortening so that a clamped branch can bend there (README, Orchard).",
    )
    goal_distance_m: tuple[float, float] = Field(
        (0.3, 0.6),
        description="With goal_rule = 'deflect': the range of the sideways distance of the goal from the "
        "start, drawn per branch from the campaign seed and the branch's index [m] (the paper's goal: 0.54 m "
        "away).",
    )
    goal_max_deflection: float = Field(
        0.5,
        gt=0,
        le=1,
        description="With goal_rule = 'deflect': the largest sideways distance as a fraction of the branch's "
        "reach (base to grasp point); a shorter shoot is deflected that far [-].",
    )
    settle_s: float = Field(0.3, ge=0, description="Settle time at the start before taring [s].")
    max_replans: int | None = Field(
        None,
        ge=0,
        le=100_000,
        description="Optional cap on replans (not in the paper): a trial that would replan once more ends "
        "with outcome 'replan-limit'. Omit for no cap.",
    )
    seed: int = Field(2025, ge=0, lt=2**63, description="Campaign seed; every trial seed derives from it.")
    youngs_modulus_jitter: float = Field(
        0.0, ge=0, lt=1, description="Per-trial relative jitter of E (uniform +-fraction)."
    )
    goal_oracle: bool = Field(
        False,
        description="Record per trial the simulation's least goal-region load at the trial's E "
        "(goal_least_load_n; a rig-side probe the planners never see), to judge which trials were feasible.",
    )
    out_dir: Path = Field(Path("results/paper"), description="Campaign output directory.")

    @model_validator(mode="after")
    def _check(self) -> CampaignConfig:
        for name in ("start_quat_xyzw", "goal_quat_xyzw"):
            q = getattr(self, name)
            if q is None:
                continue
            n = sum(c * c for c in q) ** 0.5
            if abs(n - 1.0) > 1e-3:
                raise ValueError(f"{name} must be a unit quaternion (norm {n:.4f})")
        lo, hi = self.goal_distance_m
        if not 0.0 < lo <= hi:
            raise ValueError(f"goal_distance_m must be [low, high] with 0 < low <= high, got [{lo}, {hi}]")
        return self


# ----------------------------------------------------------------------------------- --set KEY=VALUE
