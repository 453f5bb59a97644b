"""The Zone enum (branchbench.zones)."""

from __future__ import annotations

import numpy as np
import pytest

from branchbench import safety_map
from branchbench.zones import ZONE_NAMES, Zone, zone_name


def test_codes_and_names() -> None:
    assert [int(z) for z in Zone] == [0, 1, 2]
    assert [z.label for z in Zone] == list(ZONE_NAMES) == ["safe", "caution", "risky"]
    assert Zone.from_name("caution") is Zone.CAUTION and zone_name(2) == "risky"
    with pytest.raises(ValueError, match="unknown zone 'unsafe' \\(valid: safe, caution, risky\\)"):
        Zone.from_name("unsafe")
    # Arrays of int8 codes compare with the members.
    assert (np.array([0, 2, 1], dtype=np.int8) == Zone.RISKY).tolist() == [False, True, False]


def test_same_codes_as_the_safety_map() -> None:
    """safety_map keeps its own Zone until it imports this one: the codes and names must agree."""
    assert {z.name: int(z) for z in safety_map.Zone} == {z.name: int(z) for z in Zone}
    assert tuple(safety_map.ZONE_NAMES) == ZONE_NAMES
