"""The whole experiment: every section of the config, cross-checked, with its digests."""

from __future__ import annotations

import hashlib
import json
from typing import Any

from pydantic import (
    model_validator,
)

from branchbench.config.section_base import Section
from branchbench.config.sections import (
    CampaignConfig,
    ModelConfig,
    PerceptionConfig,
    PlannerConfig,
    PredictiveConfig,
    SafetyMapConfig,
    SensingConfig,
    ServoConfig,
    TaskConfig,
)
from branchbench.config.world import BranchConfig, SceneConfig


class ExperimentConfig(Section):
    """A whole experiment."""

    scene: SceneConfig = SceneConfig()
    branch: BranchConfig = BranchConfig()
    model: ModelConfig = ModelConfig()
    safety_map: SafetyMapConfig = SafetyMapConfig()
    planner: PlannerConfig = PlannerConfig()
    servo: ServoConfig = ServoConfig()
    sensing: SensingConfig = SensingConfig()
    predictive: PredictiveConfig = PredictiveConfig()
    perception: PerceptionConfig = PerceptionConfig()
    task: TaskConfig = TaskConfig()
    campaign: CampaignConfig = CampaignConfig()

    @model_validator(mode="after")
    def _check(self) -> ExperimentConfig:
        if self.task.flower_arc_m > self.branch.tip_length_m:
            raise ValueError(
                f"task.flower_arc_m ({self.task.flower_arc_m} m) lies beyond the branch's free tip "
                f"(branch.tip_length_m = {self.branch.tip_length_m} m)"
            )
        if self.branch.moved_pot_shape_start > len(self.campaign.starts_m):
            raise ValueError(
                f"branch.moved_pot_shape_start = {self.branch.moved_pot_shape_start}, but campaign.starts_m "
                f"has {len(self.campaign.starts_m)} starts"
            )
        self._check_predictive()
        self._check_branch_file()
        return self

    def _check_branch_file(self) -> None:
        """A branch file's wood is the file's: the E jitter changes the config's E. One branch or a family,
        not both; the deflect goal needs a branch that the robot has seen."""
        c, b = self.campaign, self.branch
        where = "branch.file" if b.file is not None else "branch.family"
        if b.file is not None and b.family is not None:
            raise ValueError("branch.file and branch.family are both set: give one branch or one family")
        if (b.file is not None or b.family is not None) and c.youngs_modulus_jitter > 0:
            raise ValueError(
                f"{where}: campaign.youngs_modulus_jitter acts on the config's branch.youngs_modulus_pa, not "
                "the file's wood; set it to 0"
            )
        if self.scene.branch_up_in_base is not None and b.file is None:
            raise ValueError(
                "scene.branch_up_in_base: the uniform rod is compiled upright; the base direction is set "
                "from the scan of a branch file (branch.file or branch.family)"
            )
        if c.goal_rule == "deflect" and b.file is None and b.family is None:
            raise ValueError("campaign.goal_rule = 'deflect' needs branch.file or branch.family")

    def _check_predictive(self) -> None:
        """A force-predicting planner predicts the branch's load from its rest shape; a sensor tared on a
        preloaded start reads the change since the start instead, which it does not model."""
        from branchbench.config import variants

        predicting = [
            v for v in {*self.campaign.variants, self.planner.variant} if variants.get(v).predicts_force
        ]
        if predicting and self.branch.rest_shape == "straight" and self.sensing.tare:
            raise ValueError(
                f"planner variant {sorted(predicting)[0]!r} predicts the load on a branch grasped at rest; "
                "with branch.rest_shape = 'straight' and sensing.tare = true the sensor reads the change "
                "since a preloaded start (leave the variant out, or set sensing.tare = false)"
            )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (paths as strings)."""
        return json.loads(self.model_dump_json())

    def digest(self) -> str:
        """SHA-256 of the canonical JSON form; equal configs have equal digests."""
        return _sha256(self.to_dict())

    def trials_digest(self) -> str:
        """Digest of what decides the trials' results: everything but where outputs and caches live and
        the sampled-map settings. Two configs with equal trials digests give the same trials.csv."""
        data = self.to_dict()
        data.pop("safety_map")
        data["campaign"].pop("out_dir")
        data["model"].pop("cache_dir")
        return _sha256(data)


def _sha256(data: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(data, sort_keys=True, separators=(",", ":")).encode()).hexdigest()
