"""The rig's goal oracle (issue 16, item 8): the simulation's settled goal forces, affine in E, which lets it
probe twice per start and judge every trial's E."""

from __future__ import annotations

import numpy as np
import pytest

from branchbench.config.load import load_config
from branchbench.config.overrides import with_overrides
from branchbench.experiment.goal_oracle import least_level_at, settled_goal_forces
from branchbench.experiment.rig import TrialRig
from branchbench.experiment.trial_spec import with_youngs_modulus


def test_the_goal_forces_are_affine_in_e(tmp_path_factory: pytest.TempPathFactory) -> None:
    """With the rod's positions fixed by the grasp, its elastic load is proportional to E and its weight's
    share is not: the force at 1.5 E, read directly, equals the line through 1 E and 2 E. Tolerance 0.3 N:
    the servo's 2 mm final tolerance times the branch's stiffness there (~50 N/m at 2 E) and the sensor's
    settling, well under the 1.6 N that a pure proportion misses by at 2 E."""
    cfg = with_overrides(
        load_config("configs/smoke.toml"), {"model.cache_dir": str(tmp_path_factory.mktemp("c"))}
    )
    rig = TrialRig(cfg, variant_names=("informed",))
    st = rig.task.start(1)
    E = cfg.branch.youngs_modulus_pa
    f = {}
    for factor in (1.0, 1.5, 2.0):
        c = with_youngs_modulus(cfg, factor * E)
        f[factor] = settled_goal_forces(c, rig.model, rig.simulation(st, c), st, n_best=2)
    assert np.isfinite(f[1.0]).all() and np.abs(f[1.0]).max() > 5.0  # a real load, not the weight alone
    line = f[1.0] + 0.5 * (f[2.0] - f[1.0])
    assert np.abs(f[1.5] - line).max() < 0.3
    mode = cfg.sensing.threshold_mode
    assert least_level_at(f[1.0], f[2.0], 1.5, mode) == pytest.approx(
        least_level_at(f[1.5], f[1.5], 1.0, mode), abs=0.3
    )
