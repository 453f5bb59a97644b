"""branch.placement (issue 16, item 5): one branch at every start with its pot moved, or a natural branch per
start; and the flower's turn from its natural facing (item 4)."""

from __future__ import annotations

import numpy as np
import pytest

from branchbench.config.load import load_config
from branchbench.config.overrides import with_overrides
from branchbench.errors import ConfigError
from branchbench.experiment.task import build_task


def test_a_moved_pot_is_one_branch_translated_to_every_start() -> None:
    """Every start holds the same rest shape, its base moved by exactly the start's offset from the shape's
    own start, so the grasp point is where the start is and the branch is at rest there."""
    cfg = with_overrides(
        load_config("configs/paper.toml"),
        {"branch.placement": "moved-pot", "branch.moved_pot_shape_start": 5},
    )
    task = build_task(cfg)
    ref = task.starts[4].rest
    assert np.array_equal(ref.base_in_base_m, np.asarray(cfg.scene.branch_base_in_base_m, dtype=float))
    for st, p in zip(task.starts, cfg.campaign.starts_m, strict=True):
        r = st.rest
        assert np.array_equal(r.rest_coeffs, ref.rest_coeffs)
        shift = np.asarray(p) - ref.p_start_in_base
        assert np.allclose(r.base_in_base_m, ref.base_in_base_m + shift, atol=1e-12)
        assert np.allclose(r.points_in_base - r.base_in_base_m, ref.points_in_base - ref.base_in_base_m)
        assert np.allclose(r.p_start_in_base, p)


def test_per_start_branches_share_the_scene_base_and_differ_in_shape() -> None:
    task = build_task(load_config("configs/paper.toml"))
    bases = np.array([st.rest.base_in_base_m for st in task.starts])
    assert np.ptp(bases, axis=0).max() == 0.0
    assert not np.allclose(task.starts[0].rest.rest_coeffs, task.starts[1].rest.rest_coeffs)


def test_the_flower_turns_by_the_configured_angle() -> None:
    """The camera is turned by task.flower_turn_deg about the vertical from the flowers' mean natural facing,
    so each start's goal orientation differs from its natural one by about that angle (the aim rotation
    is the smallest that faces the camera: within 2 degrees of it, as the natural facings spread)."""
    for turn in (0.0, 20.0):
        cfg = with_overrides(load_config("configs/paper.toml"), {"task.flower_turn_deg": turn})
        task = build_task(cfg)
        turns = np.degrees([st.turn_rad for st in task.starts])
        assert np.all(np.abs(turns - turn) < 2.0), turns


def test_a_moved_pot_shape_start_beyond_the_starts_is_refused() -> None:
    with pytest.raises(ConfigError, match="moved_pot_shape_start = 6, but campaign.starts_m has 5 starts"):
        with_overrides(load_config("configs/paper.toml"), {"branch.moved_pot_shape_start": 6})
