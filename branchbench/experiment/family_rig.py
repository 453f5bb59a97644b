"""Trials across a family of branches (``branch.family``): one :class:`~branchbench.experiment.rig.TrialRig`
per branch, built on first use.

Start ``s`` of a family campaign is branch ``s`` of the family (:mod:`branchbench.config.family`); its
trials run on the rig of that branch's one-branch config, as start 1 of it, and their rows say start ``s``.
The trial's seed is the campaign's (from the campaign seed, ``s`` and the trial number), so the variants
are paired on each branch and the branches differ. A worker keeps the rigs of its last few branches (each
holds compiled simulations and planners); a family campaign lists its trials branch by branch, so that a
worker's rig is reused (:func:`branchbench.experiment.campaign.trial_specs`).
"""

from __future__ import annotations

import dataclasses
from collections import OrderedDict
from collections.abc import Sequence
from typing import TYPE_CHECKING

from branchbench.config.experiment import ExperimentConfig
from branchbench.config.family import branch_config, family_files
from branchbench.experiment.rig import TrialRig, prebuild_dense_maps
from branchbench.experiment.trial_result import TrialResult
from branchbench.experiment.trial_spec import TrialSpec

if TYPE_CHECKING:
    from branchbench.io.log_writer import TrialLog
    from branchbench.sim.results import FollowResult
    from branchbench.sim.simulation import Simulation

#: Branch rigs kept per process; the least recently used is dropped beyond this.
_MAX_RIGS = 2


class FamilyRig:
    """The rigs of a family's branches, with :class:`TrialRig`'s ``run`` and ``run_detailed``."""

    def __init__(self, cfg: ExperimentConfig, variant_names: Sequence[str] | None = None) -> None:
        self.cfg = cfg
        self.files = family_files(cfg)
        names = (*cfg.campaign.variants, cfg.planner.variant) if variant_names is None else variant_names
        self.variant_names = tuple(dict.fromkeys(names))
        self._rigs: OrderedDict[int, TrialRig] = OrderedDict()

    def branch_rig(self, start: int) -> TrialRig:
        """The rig of branch ``start`` (1-based), built on first use."""
        if start not in self._rigs:
            if len(self._rigs) >= _MAX_RIGS:
                self._rigs.popitem(last=False)
            cfg = branch_config(self.cfg, self.files, start)
            self._rigs[start] = TrialRig(cfg, variant_names=self.variant_names, branch_index=start)
        self._rigs.move_to_end(start)
        return self._rigs[start]

    def run(self, spec: TrialSpec, log: TrialLog | None = None) -> TrialResult:
        """Run one trial of the family campaign."""
        return self.run_detailed(spec, log)[0]

    def run_detailed(
        self, spec: TrialSpec, log: TrialLog | None = None, record_qpos_hz: float | None = None
    ) -> tuple[TrialResult, list[FollowResult], Simulation | None]:
        """:meth:`TrialRig.run_detailed` on the spec's branch; the row says the family's start."""
        rig = self.branch_rig(spec.start)
        result, follows, sim = rig.run_detailed(dataclasses.replace(spec, start=1), log, record_qpos_hz)
        return dataclasses.replace(result, start=spec.start), follows, sim

    def prebuild(self, starts: Sequence[int] | None = None) -> list[str]:
        """Build (or load) the dense maps (:func:`prebuild_dense_maps`) of the branches of ``starts``
        (1-based; None: every branch); their keys, in order."""
        keys: dict[str, None] = {}
        for start in sorted(set(starts)) if starts is not None else range(1, len(self.files) + 1):
            keys.update(dict.fromkeys(prebuild_dense_maps(self.branch_rig(start))))
        return list(keys)


def make_rig(cfg: ExperimentConfig, variant_names: Sequence[str] | None = None) -> TrialRig | FamilyRig:
    """The rig of ``cfg``: a family's (``branch.family``) or one branch's."""
    if cfg.branch.family is not None:
        return FamilyRig(cfg, variant_names)
    return TrialRig(cfg, variant_names=variant_names)


def prebuild_maps(rig: TrialRig | FamilyRig, starts: Sequence[int] | None = None) -> list[str]:
    """Build (or load) every dense map the rig's trials of ``starts`` read (None: all); their cache keys."""
    return rig.prebuild(starts) if isinstance(rig, FamilyRig) else prebuild_dense_maps(rig)
