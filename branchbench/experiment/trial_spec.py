"""Which trial: its (variant, start, trial) key, its seed and random streams, and the branch jitter drawn
from them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from branchbench.config import variants
from branchbench.config.experiment import ExperimentConfig


@dataclass(frozen=True)
class TrialSpec:
    """Which trial: variant, 1-based start index and trial number, and its seeds.

    ``seed`` is shared by the variants of the same (start, trial) so that they face the same branch jitter
    and sensor noise (a paired comparison); the planner stream adds the variant.
    """

    variant: str
    start: int
    trial: int
    seed: int

    @property
    def key(self) -> str:
        return f"{self.variant}-s{self.start}-t{self.trial}"


def trial_seed(campaign_seed: int, start: int, trial: int) -> int:
    """Seed of one (start, trial) pair, derived from the campaign seed (order-independent)."""
    return int(np.random.SeedSequence([campaign_seed, start, trial]).generate_state(1)[0])


def trial_streams(spec: TrialSpec) -> tuple[np.random.Generator, np.random.Generator, np.random.Generator]:
    """(branch jitter, sensor noise, planner) generators of a trial."""
    branch_ss, sensor_ss, plan_ss = np.random.SeedSequence(spec.seed).spawn(3)
    index = variants.get(spec.variant).seed_index  # stable, whatever order a campaign lists the variants in
    plan_ss = np.random.SeedSequence([int(plan_ss.generate_state(1)[0]), index])
    return np.random.default_rng(branch_ss), np.random.default_rng(sensor_ss), np.random.default_rng(plan_ss)


def jittered_config(cfg: ExperimentConfig, rng: np.random.Generator) -> ExperimentConfig:
    """The trial's config: Young's modulus jittered uniformly by +-``campaign.youngs_modulus_jitter``."""
    j = cfg.campaign.youngs_modulus_jitter
    factor = float(rng.uniform(1.0 - j, 1.0 + j)) if j > 0 else 1.0
    if factor == 1.0:
        return cfg
    return with_youngs_modulus(cfg, cfg.branch.youngs_modulus_pa * factor)


def with_youngs_modulus(cfg: ExperimentConfig, youngs_modulus_pa: float) -> ExperimentConfig:
    """``cfg`` with the branch's Young's modulus set (a copy; no validation re-run, as for a jitter)."""
    branch = cfg.branch.model_copy(update={"youngs_modulus_pa": youngs_modulus_pa})
    return cfg.model_copy(update={"branch": branch})
