"""The branch's elastic deformation energy: what its joint springs store, relative to the compiled shape.

The chain (:mod:`branchbench.sim.branch_rod`) is stress-free in the shape it was compiled in: each node's
bend and twist hinges and the base's axial slide have MuJoCo springs whose reference ``qpos_spring`` is the
compiled configuration (a hinge's or slide's ``springref``, 0 by default; the rod sets none). Their stiffness
is the continuum's over the node's stretch (``E I / Δs``, ``G J / Δs``, ``E A / L``), so the springs' energy

    U = ½ Σ_j k_j (q_j − q_spring,j)²   [J]

is the discrete form of ½ ∫ E I (κ − κ₀)² + G J (τ − τ₀)² ds plus the axial ½ E A / L x². It is the spring
part of the potential MuJoCo reports with ``mjENBL_ENERGY`` (``mjData.energy[0]``, which adds gravity),
without enabling it: one dot product per sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np


@dataclass(frozen=True)
class RodSprings:
    """The rod's joint springs, resolved once: where each sits in qpos, its stiffness and its reference."""

    qpos_adr: np.ndarray  # (k,) qpos addresses of the rod's hinges and slide
    stiffness: np.ndarray  # (k,) [N m/rad] (hinges), [N/m] (slide)
    qpos_spring: np.ndarray  # (k,) spring references [rad], [m]

    def __post_init__(self) -> None:
        for v in (self.qpos_adr, self.stiffness, self.qpos_spring):
            v.setflags(write=False)


def rod_springs(model: mujoco.MjModel, segment_body: np.ndarray) -> RodSprings:
    """The springs of every joint on the rod's segment bodies (``SceneIds.segment_body``).

    Raises:
        ValueError: a rod joint is not a hinge or slide (a ball or free joint has no scalar spring).
    """
    joints = np.flatnonzero(np.isin(model.jnt_bodyid, np.asarray(segment_body)))
    scalar = (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE)
    if not np.isin(model.jnt_type[joints], scalar).all():
        raise ValueError("the rod's joints must be hinges and slides")
    adr = model.jnt_qposadr[joints].copy()
    return RodSprings(adr, model.jnt_stiffness[joints].copy(), model.qpos_spring[adr].copy())


def deformation_energy_j(springs: RodSprings, qpos: np.ndarray) -> float:
    """The elastic energy ½ Σ k (q − q_spring)² the rod stores in configuration ``qpos`` (nq,) [J]."""
    dq = qpos[springs.qpos_adr] - springs.qpos_spring
    return 0.5 * float(np.dot(springs.stiffness * dq, dq))
