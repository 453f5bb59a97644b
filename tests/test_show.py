"""`branchbench show`: one trial's figure from its MCAP, for people without Foxglove."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest
from bad_input_helpers import assert_one_line, invoke
from test_report import _make_run

from branchbench.report.trial_view import trial_figure


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = _make_run(tmp_path_factory.mktemp("show") / "run", starts=(1,), trials=2)
    df = pd.read_csv(root / "trials.csv")
    df.loc[(df["variant"] == "force-aware") & (df["trial"] == 0), "ei_estimate_n_m2"] = 41.5
    df.to_csv(root / "trials.csv", index=False)
    return root


def test_figure_holds_traces_events_paths_and_ei(run: Path) -> None:
    fig = trial_figure(run / "mcap" / "force-aware-s1-t0.mcap", run)
    ax_f, ax_t, ax_xy, ax_xz = fig.axes[:4]
    labels = {ln.get_label() for ln in ax_f.get_lines()}
    assert {"F_x", "F_y", "F_z", "|F|", "slip force", "replan"} <= labels
    assert {ln.get_label() for ln in ax_t.get_lines()} >= {"T_x", "T_y", "T_z"}
    xy = {ln.get_label() for ln in ax_xy.get_lines()}
    assert "first plan" in xy and "executed" in xy
    title = fig.get_suptitle()
    assert "force-aware, start 1, trial 0" in title and "bound ±40 N" in title and "(from run.json)" in title
    assert "final EI estimate 41.5 N m^2" in title


def test_a_bag_alone_says_where_its_bound_is_from_and_that_it_has_no_ei(run: Path, tmp_path: Path) -> None:
    bag = tmp_path / "robot.mcap"
    bag.write_bytes((run / "mcap" / "baseline-s1-t1.mcap").read_bytes())
    title = trial_figure(bag, None).get_suptitle()
    assert "(from the paper's defaults)" in title and "no EI estimate (the MCAP carries none" in title


def test_cli_writes_the_figure_and_refuses_in_one_line(run: Path, tmp_path: Path) -> None:
    out = tmp_path / "t.png"
    res = invoke("show", run, "informed-s1-t1", "--out", out)
    assert res.exit_code == 0 and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    res = invoke("show", run / "mcap" / "informed-s1-t0.mcap", "--out", tmp_path / "u.png")
    assert res.exit_code == 0 and (tmp_path / "u.png").is_file()
    assert_one_line(invoke("show", run), 2, "a run directory; name a trial too")
    assert_one_line(invoke("show", run, "nope-s1-t1"), 2, "no such trial log", "informed-s1-t0")
    assert_one_line(invoke("show", tmp_path / "missing.mcap"), 2, "no such file")
