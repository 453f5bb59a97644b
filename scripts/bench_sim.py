"""Simulation speed (issue 3 item 8) and the force calibration table (issue 3, "Calibration").

Usage:
    .venv/bin/python scripts/bench_sim.py [--config configs/paper.toml] [--repeats 5] [--calibration]

Prints, for the default scene:
  * bare ``mj_step`` rate with the arm holding start 1 (grasp on);
  * for the straight start -> goal segment of every paper start, the full loop (servo + sensing + MCAP
    logging): real-time factor, control ticks per wall second, and wall time per simulated second against
    the physics alone on the same trajectory (``mj_step`` timed inside the loop);
  * with ``--calibration``: peak tared force per start (per axis and norm), peak true grasp force, and the
    pull-beyond-reach run (peak force and slip).
Figures are medians over ``--repeats`` runs.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np

import branchbench.simulation as simulation
from branchbench.config import load_config
from branchbench.log import TrialLog
from branchbench.simulation import Simulation


class _TimedStep:
    """Wraps mujoco.mj_step to accumulate the wall time spent in physics."""

    def __init__(self) -> None:
        self.total_s = 0.0
        self.steps = 0
        self._step = mujoco.mj_step

    def __call__(self, m, d, nstep=1):
        t = time.perf_counter()
        self._step(m, d, nstep)
        self.total_s += time.perf_counter() - t
        self.steps += nstep


def _segment(a, b, spacing):
    n = max(2, int(np.ceil(np.linalg.norm(np.subtract(b, a)) / spacing)) + 1)
    return np.linspace(a, b, n)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", type=Path, default=Path("configs/paper.toml"))
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--calibration", action="store_true")
    args = ap.parse_args()
    cfg = load_config(args.config)
    quat = np.array(cfg.campaign.start_quat_xyzw)
    goal = np.array(cfg.campaign.goal_m)
    spacing = cfg.planner.waypoint_spacing_m
    sim = Simulation.build(cfg, np.random.default_rng(cfg.campaign.seed))
    m = sim.model
    print(f"scene: nq={m.nq} nv={m.nv} rod vertices={sim.scene.geometry.n_vertices} dt={m.opt.timestep} s")

    # Bare mj_step: the arm holding start 1 with the grasp on.
    rates = []
    for _ in range(args.repeats):
        sim.reset_to_start(np.array(cfg.campaign.starts_m[0]), quat)
        n = 2000
        t = time.perf_counter()
        mujoco.mj_step(m, sim.data, n)
        rates.append(n / (time.perf_counter() - t))
    bare = statistics.median(rates)
    print(f"bare mj_step (holding start 1): {bare:,.0f} steps/s = {bare * m.opt.timestep:.1f}x real time")

    timer = _TimedStep()
    simulation.mujoco.mj_step = timer  # the executor calls mujoco.mj_step through its module
    print("\nfull loop (servo + sensing + MCAP logging), straight segment start -> goal, median of runs:")
    print("start | sim s | RTF  | ticks/s | wall/sim s [ms] | physics/sim s [ms] | ratio")
    ratios, rtfs = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i, s in enumerate(cfg.campaign.starts_m, 1):
            rows = []
            for _ in range(args.repeats):
                sim.reset_to_start(np.array(s), quat)
                p = _segment(s, goal, spacing)
                timer.total_s = 0.0
                with TrialLog(Path(tmp) / "t.mcap") as log:
                    t = time.perf_counter()
                    r = sim.follow(
                        p, np.tile(quat, (len(p), 1)), stop_on_force=False, time_limit_s=60, log=log
                    )
                    wall = time.perf_counter() - t
                sim_s = r.t_end_s - r.t_start_s
                rows.append((sim_s, wall, timer.total_s))
            sim_s = statistics.median(x[0] for x in rows)
            wall = statistics.median(x[1] for x in rows)
            phys = statistics.median(x[2] for x in rows)
            ticks = sim_s * cfg.servo.rate_hz / wall
            ratios.append(wall / phys)
            rtfs.append(sim_s / wall)
            print(
                f"  {i}   | {sim_s:5.1f} | {sim_s / wall:4.1f} | {ticks:7.0f} | "
                f"{1000 * wall / sim_s:15.1f} | {1000 * phys / sim_s:18.1f} | {wall / phys:.2f}"
            )
    simulation.mujoco.mj_step = timer._step
    print(
        f"median real-time factor {statistics.median(rtfs):.1f}x (target >= 10x); median wall/physics "
        f"{statistics.median(ratios):.2f} (target <= 1.5)"
    )

    if not args.calibration:
        return
    EI = cfg.branch.bending_stiffness_n_m2
    print(
        f"\ncalibration: E = {cfg.branch.youngs_modulus_pa:.3g} Pa, r = {cfg.branch.radius_m * 1000:.1f} mm, "
        f"EI = {EI:.2f} N m^2, L = {cfg.branch.grasp_arc_length_m} m, seed {cfg.campaign.seed}"
    )
    print("start | peak |Fx| |Fy| |Fz| [N] | peak |F| [N] | true grasp force peak [N] | slip")
    for i, s in enumerate(cfg.campaign.starts_m, 1):
        sim.reset_to_start(np.array(s), quat)
        p = _segment(s, goal, spacing)
        r = sim.follow(p, np.tile(quat, (len(p), 1)), stop_on_force=False, time_limit_s=60)
        f = r.peak_force_n
        print(
            f"  {i}   | {f[0]:5.1f} {f[1]:5.1f} {f[2]:5.1f}     | {r.peak_force_norm_n:11.1f} | "
            f"{r.grasp_force_true_n:25.1f} | {r.slipped}"
        )
    s = np.array(cfg.campaign.starts_m[0])
    base = np.array(cfg.scene.branch_base_in_base_m)
    sim.reset_to_start(s, quat)
    end = base + (s - base) / np.linalg.norm(s - base) * 1.15 * cfg.branch.grasp_arc_length_m
    p = _segment(s, end, spacing)
    r = sim.follow(p, np.tile(quat, (len(p), 1)), stop_on_force=False, time_limit_s=60)
    d_slip = np.linalg.norm(r.executed_path_in_base[-1] - base)
    print(
        f"pull beyond reach from start 1: status {r.status}, peak |F| {r.peak_force_norm_n:.1f} N, "
        f"true grasp force {r.grasp_force_true_n:.1f} N, slipped {r.slipped} at |p - base| = {d_slip:.3f} m"
    )


if __name__ == "__main__":
    main()
