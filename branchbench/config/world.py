"""The simulated world: the robot's scene and the branch that the simulation compiles (what the planners
may not read: they perceive the branch instead).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field

from branchbench.config.section_base import Section, Vec3


class SceneConfig(Section):
    """The simulated world: robot mount, branch base, physics step."""

    branch_base_in_base_m: Vec3 = Field(
        (1.1, 0.7, -1.0),
        description="Clamped base of the branch in the robot base frame [m]. Calibrated with the arc length "
        "(README, calibration): the plant stands on the floor behind the starts, so that every start and the "
        "goal are in the model's safe zone and the branch swings little about its base between them.",
    )
    branch_up_in_base: Vec3 | None = Field(
        None,
        description="The branch's direction at its clamped base, as the planners' model takes it (unit, "
        "pointing up). None: vertical, the paper's pot. With branch.file or branch.family it is set from "
        "the scan (the first perception.base_span_m of it), and the model is clamped along it (README, "
        "Orchard); a uniform rod is compiled upright, so it cannot be set for one.",
    )
    timestep_s: float = Field(0.002, ge=1e-5, le=0.01, description="MuJoCo physics step [s].")
    gravity_m_s2: float = Field(9.81, ge=0, description="Gravity magnitude, along -z [m/s^2].")
    joint_kp_nm_rad: tuple[float, float, float, float, float, float] = Field(
        (20000.0, 20000.0, 10000.0, 3000.0, 3000.0, 2000.0),
        description="Position actuator stiffness per UR5 joint [N m/rad] (torque clipped to URDF effort).",
    )
    joint_dampratio: float = Field(1.0, gt=0, description="Position actuator damping ratio [-].")
    joint_armature_kg_m2: float = Field(
        0.1, ge=0, description="Joint armature (reflected rotor inertia) added to every arm joint [kg m^2]."
    )
    gripper_mass_kg: float = Field(1.2, gt=0, description="Mass of FT300 + gripper below the sensor [kg].")
    grasp_offset_m: float = Field(
        0.15, gt=0, description="Distance from tool0 (sensor flange) to the grasp point along tool0 z [m]."
    )
    constraint_timeconst_s: float = Field(
        1e-4,
        gt=0,
        description="solref time constant of the rod's edge equality and of the grasp connects [s]; the "
        "default 0.02 lets the light rod stretch ~15% under load.",
    )
    ik_seed_q_rad: tuple[float, float, float, float, float, float] = Field(
        (0.0, -1.2, 1.6, -0.4, 1.5708, 0.0),
        description="Joint vector from which start IK begins (elbow up, wrist pointing forward) [rad].",
    )


class BranchConfig(Section):
    """The elastic branch: the config's uniform rod, or a branch file (``file``)."""

    file: Path | None = Field(
        None,
        description="A branch file (configs/branches/*.toml) for the simulation to compile instead of the "
        "uniform rod: its centreline (its first point is the branch base), r(s), wood, knots and masses, "
        "settled under gravity; the trial's one start is its grasp point there, grasp_arc_length_m is "
        "replaced by the file's length minus tip_length_m. The planners never read it: they get a scan "
        "of the settled branch, the grasp point, and the nominal EI of youngs_modulus_pa and radius_m. "
        "None: the uniform rod of the keys below.",
    )
    family: str | None = Field(
        None,
        description="A family of branch files for a campaign across branches (`branchbench branches "
        "generate`): a directory of branch-*.toml, or the name of a family shipped with the package "
        "('orchard': configs/branches/orchard). Start s of the campaign is the s-th file, sorted, run as "
        "with branch.file; campaign.starts_m is not used. None: one branch.",
    )

    grasp_arc_length_m: float = Field(
        2.0, gt=0, description="Arc length L from the clamped base to the grasp point [m]."
    )
    tip_length_m: float = Field(
        0.10, ge=0, description="Free length of branch beyond the grasp point [m] (carries the flower)."
    )
    radius_m: float = Field(0.006, gt=0, description="Cross-section radius [m].")
    youngs_modulus_pa: float = Field(
        7.1e9,
        gt=0,
        description="Young's modulus E [Pa]. Calibrated (README, rule (a)): from every start the goal region "
        "holds a pose loaded at least 5 N under the 40 N bound.",
    )
    shear_modulus_pa: float = Field(
        5.7e8,
        gt=0,
        description="Shear modulus G of the wood [Pa]: the branch's twist stiffness G J. Wood is far from "
        "isotropic: G_LT / E_L is 0.062-0.097 for hardwoods (USDA Wood Handbook FPL-GTR-282, Table 5-1; "
        "black cherry 0.097), against the 0.38 that E / 2(1 + nu) gives; 5.7e8 is 0.08 x 7.1 GPa.",
    )
    poisson_ratio: float = Field(
        0.3,
        gt=-1,
        lt=0.5,
        description="Poisson ratio [-]. Not used by the simulation since the twist stiffness comes from "
        "shear_modulus_pa (an isotropic G = E / 2(1 + nu) would make wood 4-6x too stiff in torsion); "
        "kept so that earlier configs load.",
    )
    density_kg_m3: float = Field(700.0, gt=0, description="Wood density [kg/m^3].")
    damping: float = Field(
        0.05, ge=0, description="Rod damping, Rayleigh: each hinge's damping is this times its stiffness [s]."
    )
    segments: int = Field(
        30,
        ge=4,
        le=200,
        description="Number of rigid rod segments between base and grasp point (README, Simulation: 30 "
        "segments hold the large-deflection elastica to about 1 mm at the tip and cost 0.6x the 60-edge "
        "flex rod of before).",
    )
    placement: Literal["per-start", "moved-pot"] = Field(
        "per-start",
        description="Where the branch stands at each start: 'per-start' (each start is its own natural "
        "branch, the model's shape there, at scene.branch_base_in_base_m) or 'moved-pot' (one branch, "
        "one rest shape, the model's shape at branch.moved_pot_shape_start; its pot is moved for every "
        "other start so that the branch is at rest there: the paper's single branch at five start poses).",
    )
    moved_pot_shape_start: int = Field(
        1,
        ge=1,
        description="With placement = 'moved-pot': the start whose natural shape (at "
        "scene.branch_base_in_base_m) is the one branch, 1-based.",
    )
    rest_shape: Literal["start", "straight"] = Field(
        "start",
        description="Stress-free shape of the rod: 'start' (the geometric model's shape at the trial's "
        "start: the branch is grasped in its natural pose, unloaded, so each start is its own natural "
        "branch; one compiled model per start) or 'straight' (a straight vertical rod placed, preloaded, on "
        "the model's shape at the start).",
    )
    grasp: Literal["ball", "clamped"] = Field(
        "clamped",
        description="Grasp constraint: 'clamped' (three connects: the gripper holds the branch's position "
        "and tangent, like the paper's Robotiq gripper, so the wrist feels torque) or 'ball' (one connect, "
        "the branch may pivot in the fingers).",
    )
    slip_force_n: float = Field(
        100.0, gt=0, description="Grasp force above which the branch slips out of the gripper [N]."
    )
    slip_record_s: float = Field(
        0.5, ge=0, description="Simulated time recorded after a slip, arm holding still (force drop) [s]."
    )

    @property
    def bending_stiffness_n_m2(self) -> float:
        """EI of a solid circular section [N m^2]."""
        import math

        return self.youngs_modulus_pa * math.pi * self.radius_m**4 / 4.0
