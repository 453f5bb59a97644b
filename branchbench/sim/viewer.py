"""The viewer hook: what a trial log shows in a 3D viewer, and where the flower is on the held rod."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from branchbench.sim.branch_rod import BranchGeometry

if TYPE_CHECKING:
    from branchbench.sim.ros_scene import SceneFrames


@dataclass(frozen=True)
class Viewer:
    """What a trial log shows in a 3D viewer (:mod:`branchbench.sim.ros_scene`), and where the flower is."""

    frames: SceneFrames
    geometry: BranchGeometry
    grasp_arc_length_m: float
    flower_arc_m: float
    flower_normal_in_tool: np.ndarray

    def flowers(self, rod_vertices_in_base: np.ndarray, quat_tool_xyzw: np.ndarray) -> tuple[np.ndarray, ...]:
        """Flower positions and normals (n, 3) for rods (n, V, 3) held at tool0 orientations (n, 4)."""
        from branchbench.sim.flower import flower_on_rod

        return flower_on_rod(
            rod_vertices_in_base,
            self.geometry,
            self.grasp_arc_length_m,
            self.flower_arc_m,
            quat_tool_xyzw,
            self.flower_normal_in_tool,
        )
