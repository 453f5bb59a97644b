"""Public names survive the re-layout (issue 15, item 5): the plugin face, the config keys, the CLI, the MCAP
topics and the trial table's columns. Each list below is what f253a8d offered before the package was laid
out in folders; a name may be added, never lost."""

from __future__ import annotations

import csv
from importlib.metadata import entry_points
from pathlib import Path

import pytest
from typer.testing import CliRunner

import branchbench.variants as public
from branchbench.cli import app
from branchbench.config.experiment import ExperimentConfig
from branchbench.experiment.trial_result import METRIC_COLUMNS, TrialResult
from branchbench.io import topics

ROOT = Path(__file__).resolve().parent.parent

#: Every dotted config key of f253a8d.
KEYS_F253A8D = (
    "scene.branch_base_in_base_m scene.timestep_s scene.gravity_m_s2 scene.joint_kp_nm_rad "
    "scene.joint_dampratio scene.joint_armature_kg_m2 scene.gripper_mass_kg scene.grasp_offset_m "
    "scene.constraint_timeconst_s scene.ik_seed_q_rad branch.grasp_arc_length_m branch.tip_length_m "
    "branch.radius_m branch.youngs_modulus_pa branch.poisson_ratio branch.density_kg_m3 branch.damping "
    "branch.segments branch.rest_shape branch.grasp branch.slip_force_n branch.slip_record_s "
    "model.fourier_order model.basis model.tip_angle_rad model.rest model.quadrature_points "
    "model.curve_points model.zone_tolerance model.dense_r_cells model.dense_z_cells model.cache_dir "
    "safety_map.samples safety_map.seed safety_map.out_dir planner.variant planner.step_m "
    "planner.neighbour_radius_m planner.goal_radius_m planner.edge_resolution_m planner.max_iterations "
    "planner.refine_iterations planner.refine_time_s planner.goal_bias planner.workspace_min_m "
    "planner.workspace_max_m planner.penalty_radius_m planner.penalty_epsilon_m planner.penalty_weight_m2 "
    "planner.waypoint_spacing_m planner.max_time_s planner.replan_refine_iterations "
    "planner.goal_margin_m planner.finish_at_goal_center planner.exit_grid_m servo.rate_hz servo.kp "
    "servo.damping servo.max_joint_speed_rad_s servo.max_tool_speed_m_s "
    "servo.max_tool_angular_speed_rad_s servo.max_tracking_error_rad servo.stuck_progress_m "
    "servo.position_tolerance_m servo.orientation_tolerance_rad servo.final_position_tolerance_m "
    "servo.final_orientation_tolerance_rad servo.waypoint_timeout_s servo.stuck_time_s "
    "sensing.threshold_n sensing.threshold_mode sensing.noise_std_n sensing.torque_noise_std_nm "
    "sensing.filter_cutoff_hz sensing.rate_hz sensing.tare sensing.rearm_margin_n "
    "sensing.unload_retreat_m sensing.unload_step_m sensing.unload_margin_n predictive.margin_n "
    "predictive.goal_slack_n predictive.prior_uncertainty predictive.ucb_sigmas "
    "predictive.force_sigma_n predictive.force_sigma_rel predictive.observation_spacing_m "
    "predictive.ucb_max_iterations predictive.learn_replan_m task.flower_arc_m "
    "task.flower_normal_in_tool task.camera_m task.camera_distance_m campaign.goal_m campaign.starts_m "
    "campaign.start_quat_xyzw campaign.goal_quat_xyzw campaign.trials_per_start campaign.variants "
    "campaign.time_limit_s campaign.settle_s campaign.max_replans campaign.seed "
    "campaign.youngs_modulus_jitter campaign.out_dir"
).split()

#: The plugin API of ``branchbench.variants`` (README's plugin example uses the first six).
PLUGIN_NAMES = (
    "Variant",
    "PlannerStrategy",
    "INFORMED",
    "FeasibleSet",
    "Intersection",
    "plugin_seed_index",
    "BOX",
    "register",
    "unregister",
    "registry",
    "names",
    "get",
    "ordered",
    "paper_table_variant",
    "BUILTIN",
    "ENTRY_POINT_GROUP",
)

COMMANDS = ("safety-map", "plan", "execute", "run-trials", "sweep", "report", "config")

TOPICS = {
    "WRENCH_TOPIC": "/force_torque_sensor_broadcaster/wrench",
    "TOOL_POSE_TOPIC": "/tool_pose",
    "GRASP_POSE_TOPIC": "/grasp_pose",
    "JOINT_STATES_TOPIC": "/joint_states",
    "PLAN_TOPIC": "/plan",
    "EVENTS_TOPIC": "/events",
    "TF_TOPIC": "/tf",
    "TF_STATIC_TOPIC": "/tf_static",
    "ROBOT_DESCRIPTION_TOPIC": "/robot_description",
    "MARKERS_TOPIC": "/branch/markers",
}


def _keys() -> set[str]:
    return {
        f"{section}.{name}"
        for section, field in ExperimentConfig.model_fields.items()
        for name in field.annotation.model_fields  # type: ignore[union-attr]
    }


def test_every_config_key_of_before_the_layout_is_still_a_key() -> None:
    assert not set(KEYS_F253A8D) - _keys()


@pytest.mark.parametrize("name", PLUGIN_NAMES)
def test_the_plugin_face_offers_its_names(name: str) -> None:
    assert hasattr(public, name), name


def test_the_entry_point_group_is_unchanged() -> None:
    assert public.ENTRY_POINT_GROUP == "branchbench.variants"
    assert isinstance(entry_points(group=public.ENTRY_POINT_GROUP), type(entry_points(group="x")))


def test_builtin_variants_keep_their_strategies_of_the_paper() -> None:
    by_name = {v.name: public.strategy_of(v) for v in public.BUILTIN}
    assert by_name["baseline"] is public.BOX
    assert all(by_name[n] is public.INFORMED for n in ("informed", "force-aware", "predictive"))


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_is_still_there(command: str) -> None:
    res = CliRunner().invoke(app, [command, "--help"])
    assert res.exit_code == 0, res.output


@pytest.mark.parametrize(("name", "topic"), TOPICS.items())
def test_mcap_topics_are_unchanged(name: str, topic: str) -> None:
    assert getattr(topics, name) == topic


@pytest.mark.parametrize("table", ["paper", "preloaded", "stiff", "unknown-stiffness"])
def test_committed_trial_tables_have_the_code_s_columns(table: str) -> None:
    """The committed trials.csv files were written by this code's TrialResult, column for column (a table
    written before the per-trial metrics of issue 19, item 5, without those: the report reads them as NaN)."""
    with (ROOT / "results" / table / "trials.csv").open(newline="") as f:
        header = next(csv.reader(f))
    columns = list(TrialResult.__dataclass_fields__)
    assert header in (columns, [c for c in columns if c not in METRIC_COLUMNS])
