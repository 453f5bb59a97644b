"""`branchbench config keys` and configs/KEYS.md: every key, from the typed config, kept equal to the code."""

from __future__ import annotations

from pathlib import Path

from typer.testing import CliRunner

from branchbench.cli import app
from branchbench.config.experiment import ExperimentConfig
from branchbench.config.keys import config_keys, keys_markdown

KEYS_MD = Path(__file__).resolve().parents[1] / "configs" / "KEYS.md"


def _flat(data: dict, prefix: str = "") -> set[str]:
    return {f"{section}.{key}" for section, body in data.items() for key in body}


def test_keys_md_is_the_codes() -> None:
    """Regenerate with `branchbench config keys --markdown > configs/KEYS.md`."""
    assert KEYS_MD.read_text() == keys_markdown(config_keys())


def test_every_key_once_with_its_type_bounds_default_and_unit() -> None:
    keys = config_keys()
    assert [k.key for k in keys] == list(dict.fromkeys(k.key for k in keys))
    assert {k.key for k in keys} == _flat(ExperimentConfig().to_dict())
    by = {k.key: k for k in keys}
    step = by["scene.timestep_s"]
    assert (step.type, step.unit, step.bounds, step.default) == ("float", "s", ">= 1e-05, <= 0.01", "0.002")
    assert by["model.cache_dir"].default == "unset" and by["model.cache_dir"].type == "Path | None"
    assert by["scene.branch_base_in_base_m"].type == "tuple[float, float, float]"
    assert all(k.description for k in keys)
    # a key whose description ends in a unit has that unit
    assert all(k.unit for k in keys if k.description.rstrip(".").endswith("]"))


def test_config_keys_command_lists_every_key() -> None:
    res = CliRunner().invoke(app, ["config", "keys"])
    assert res.exit_code == 0
    heads = [ln.split(":", 1)[0] for ln in res.output.splitlines() if not ln.startswith(" ")]
    assert heads == [k.key for k in config_keys()]
    res = CliRunner().invoke(app, ["config", "keys", "--markdown"])
    assert res.exit_code == 0 and res.output == keys_markdown(config_keys())


def test_sweep_axis_label_is_human_with_its_unit() -> None:
    from branchbench.config.keys import key_label

    assert key_label("branch.youngs_modulus_pa") == "Young's modulus E [Pa]"
    assert key_label("sensing.threshold_n") == "Force bound that triggers replanning [N]"
    assert key_label("no.such_key") == "no.such_key"
