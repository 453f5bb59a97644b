"""A trial on a branch file: what the robot has of the branch, and the planners' config made of that alone.

With ``branch.file`` set, the simulation compiles that file (:mod:`branchbench.sim.branch_compile`) and the
planners are given only what a robot standing in front of the branch would have (issue 19, item 3):

* **The branch as it stands** (:class:`BranchSighting`, :func:`sight_branch`): the simulation settles the
  file's branch under gravity once (:func:`branchbench.sim.rest_settle.settle_rod`). Its nodes from the
  base to the grasp point are the centreline a camera sees; the planners get it only through the scan of
  :func:`branchbench.experiment.perception.perceive_branch` (``perception.noise_m`` on every point), fitted
  by the planar model.
* **The grasp point and the start.** The grasp point is the settled node at the grasp arc length, which is
  ``branch.tip_length_m`` short of the file's free tip; the trial's one start is there, and the gripper
  closes on it along the settled branch's tangent (the grasp convention of :mod:`branchbench.model.grasp`),
  as a gripper aligns its jaws with the branch it closes on. ``campaign.starts_m`` is not used.
* **The base and the arc length** are the settled chain's: its first node (the file's first centreline
  point) and the arc length to the grasp node. A robot measures both on the scan (the trunk's joint and the
  scanned length); they are given exact, as the uniform rod's are.
* **The stiffness** is nominal: the config's ``branch.youngs_modulus_pa`` with its ``branch.radius_m``,
  E pi r^4 / 4, as for the uniform rod; ``predictive`` learns the rest online. The file's wood, radius
  profile and centreline are read by the simulation only.

:func:`sighted_config` is the config the planners and the trial records read: the experiment's, with the
branch base, the arc length and the one start set from the sighting.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from branchbench.config.experiment import ExperimentConfig
from branchbench.experiment.goal_rule import deflection_goal, goal_rng
from branchbench.experiment.perception import perceive_branch, scan_of, scanned_base_direction
from branchbench.experiment.task import RestBranch
from branchbench.geometry.orientation import matrix_to_quat_xyzw
from branchbench.model.branch_model import BranchModel
from branchbench.model.grasp import grasp_rotation


@dataclass(frozen=True)
class BranchSighting:
    """What a robot has of a branch file's branch, settled under gravity.

    Attributes:
        base_in_base_m: (3,) the branch's base [m].
        grasp_arc_length_m: Arc length from the base to the grasp point [m].
        p_grasp_in_base: (3,) the grasp point at rest [m].
        tangent_in_base: (3,) unit tangent there, base to tip.
        centreline_in_base: (K, 3) the settled branch from the base to the grasp point [m]: what a camera
            sees, read only through the scan.
    """

    base_in_base_m: np.ndarray
    grasp_arc_length_m: float
    p_grasp_in_base: np.ndarray
    tangent_in_base: np.ndarray
    centreline_in_base: np.ndarray

    def __post_init__(self) -> None:
        for name in ("base_in_base_m", "p_grasp_in_base", "tangent_in_base", "centreline_in_base"):
            getattr(self, name).setflags(write=False)


def sight_branch(cfg: ExperimentConfig) -> BranchSighting:
    """Settle the config's branch file in the simulation and take what a robot would see of it.

    Raises:
        ConfigError: the file does not load, or is too short for its free tip.
        SimulationError: the branch does not settle.
    """
    from branchbench.sim.rest_settle import settle_rod
    from branchbench.sim.scene import build_scene

    scene = build_scene(cfg)
    settled = settle_rod(scene, cfg)
    g = settled.grasp_vertex
    return BranchSighting(
        base_in_base_m=np.array(scene.branch_base_in_base_m),
        grasp_arc_length_m=float(scene.geometry.arc_length_m[g]),
        p_grasp_in_base=settled.p_grasp_in_base,
        tangent_in_base=settled.tangent_in_base,
        centreline_in_base=np.array(settled.vertices_in_base[: g + 1]),
    )


def sighted_config(
    cfg: ExperimentConfig, sighting: BranchSighting, branch_index: int = 1
) -> ExperimentConfig:
    """``cfg`` with the branch base, the grasp arc length and the one start of the sighting, and with
    ``campaign.goal_rule = "deflect"`` the branch's goal (a copy; ``branch_index``: the branch's 1-based
    index in its family, which seeds its goal draw)."""
    scan = scan_of(cfg, sighting.centreline_in_base, 1)
    up = scanned_base_direction(cfg, scan, sighting.base_in_base_m)
    scene = cfg.scene.model_copy(
        update={
            "branch_base_in_base_m": tuple(float(v) for v in sighting.base_in_base_m),
            "branch_up_in_base": tuple(float(v) for v in up),
        }
    )
    branch = cfg.branch.model_copy(update={"grasp_arc_length_m": sighting.grasp_arc_length_m})
    start = tuple(float(v) for v in sighting.p_grasp_in_base)
    update: dict[str, object] = {"starts_m": [start]}
    c = cfg.campaign
    if c.goal_rule == "deflect":
        goal = deflection_goal(
            sighting.base_in_base_m,
            sighting.p_grasp_in_base,
            c.goal_distance_m,
            c.goal_max_deflection,
            goal_rng(c.seed, branch_index),
        )
        update["goal_m"] = tuple(float(v) for v in goal.goal_in_base_m)
    campaign = c.model_copy(update=update)
    return cfg.model_copy(update={"scene": scene, "branch": branch, "campaign": campaign})


def sighted_rest(cfg: ExperimentConfig, model: BranchModel, sighting: BranchSighting) -> RestBranch:
    """The branch at the one start as the planners believe it: the settled branch for the scan, the grasp
    there, and the model's rest coefficients fitted to the scan (``cfg``: :func:`sighted_config`'s).

    Raises:
        SolverError: the model's rest shape cannot be fitted to the scan.
    """
    p = np.array(sighting.p_grasp_in_base)
    seen = RestBranch(
        start=1,
        p_start_in_base=p,
        base_in_base_m=np.array(sighting.base_in_base_m),
        rest_coeffs=np.zeros(model.n_coeffs),
        points_in_base=np.array(sighting.centreline_in_base),
        tangent_in_base=np.array(sighting.tangent_in_base),
        quat_start_xyzw=matrix_to_quat_xyzw(grasp_rotation(sighting.tangent_in_base, p)),
    )
    fit = perceive_branch(cfg, model, seen)
    return dataclasses.replace(seen, rest_coeffs=np.array(fit.rest_coeffs))
