"""Calibrate the branch placement and stiffness for the rest-at-start defaults (issue 8, item 6).

The rules, in priority order:
  (a) feasible: from every start, the goal region holds poses (goal orientation) whose load, the per-axis
      |F_i| the bound tests, is at least 5 N below the bound;
  (b) baseline paths that leave the reach ball pass 100 N and slip (checked in the simulation);
  (c) as far as (a) allows: straight start-goal segments (the informed planner's paths, to first order) peak
      between 40 and 60 N at 3 or more of the 5 starts, and below 60 N at every start.

Loads scale with E, so for a placement only the shape of the load matters: the rest-aware model (rest shape
= the start's natural branch, clamped tip angle from the gripper orientation) predicts every load per unit
E, and the E window that (a) and (c) leave follows. The script searches the branch base (x, y, z) and the arc
length L on a grid, prints the placements whose window is open, and, with ``--confirm``, confirms the chosen
one in the simulation on straight segments and on informed plans of seeds other than the campaign's.

    .venv/bin/python scripts/calibrate.py --config configs/paper.toml [--confirm] [--out results/calibration]

Nothing here is tuned towards the paper's outcomes: the rules are physical and are applied on straight
segments and non-campaign seeds only.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from branchbench.config.experiment import ExperimentConfig
from branchbench.config.load import load_config
from branchbench.config.overrides import with_default_cache, with_overrides
from branchbench.experiment.task import TaskGeometry, build_task
from branchbench.geometry.orientation import quat_angle_rad, slerp_along_path
from branchbench.model.branch_model import BranchModel
from branchbench.model.force_model import WristForceModel

RESULTS = Path("results")  # the dense-map cache of the repository: results/cache

MARGIN_N = 5.0  # rule (a): at least this far below the bound
INFORMED_BAND_N = (40.0, 60.0)  # rule (c)
BOUNDARY = 0.999  # the goal region's boundary shell, a fraction of R (issue 16, item 7)
MAX_EXTENSION = 0.95  # starts and goal within this fraction of L from the base (a taut branch is no branch)
#: Largest azimuth (about the base's vertical) between a start and the goal [deg]. The planar model swings
#: the rest shape into the plane of the grasp point for free; the real (and the simulated) branch pays that
#: swing in torsion, so the model is trusted only for moderate swings (issue 8 probe: 54 deg, 2-3 N error).
MAX_SWING_DEG = 45.0


@dataclass(frozen=True)
class Placement:
    base: tuple[float, float, float]
    length_m: float
    ok: bool
    why: str
    goal_min_per_E: tuple[float, ...] = ()  # per start, least load in the goal region / E [N/Pa]
    goal_centre_per_E: tuple[float, ...] = ()
    segment_peak_per_E: tuple[float, ...] = ()
    e_max_a: float = math.nan  # (a): E at most this [Pa]
    e_min_c: float = math.nan  # (c): 3rd-largest segment peak at 40 N
    e_max_c: float = math.nan  # (c): largest segment peak at 60 N
    safe_starts: int = 0  # starts in the paper's safe zone
    max_extension: float = math.nan  # largest |p - base| / L over the starts and the goal
    max_swing_deg: float = math.nan
    max_rotation_deg: float = math.nan  # largest gripper rotation from a start to the goal

    @property
    def window(self) -> float:
        """E window ratio min(E_a, E_c_max) / E_c_min: >= 1 means (a) and (c) hold together."""
        return min(self.e_max_a, self.e_max_c) / self.e_min_c


def swing_deg(starts: np.ndarray, goal: np.ndarray, base: np.ndarray) -> np.ndarray:
    """Azimuth about the base's vertical between each start and the goal (n,) [deg]."""
    az = np.arctan2((starts - base)[:, 1], (starts - base)[:, 0])
    az_goal = math.atan2(goal[1] - base[1], goal[0] - base[0])
    return np.degrees(np.abs(np.angle(np.exp(1j * (az - az_goal)))))


def straight_to_region(start: np.ndarray, goal: np.ndarray, radius_m: float, n: int = 25) -> np.ndarray:
    """The straight segment from the start to where it enters the goal region (n, 3) [m]: a trial stops
    there (the paper's success rule)."""
    d = float(np.linalg.norm(goal - start))
    end = start + (goal - start) * max(0.0, (d - radius_m) / d)
    return np.linspace(start, end, n)


def goal_ball_points(centre: np.ndarray, radius: float) -> np.ndarray:
    """Centre, two Fibonacci shells (0.5 R and 0.9 R, 24 points each) and the boundary (BOUNDARY R, 200
    points) of the goal region (n, 3) [m]. The least load lies on the boundary (a load grows away from the
    start), so the boundary is sampled densely (issue 16, item 7: 0.5 R and 0.9 R alone stopped short)."""
    shells = [centre[None, :]]
    for frac, n in ((0.5, 24), (0.9, 24), (BOUNDARY, 200)):
        shells.append(centre + frac * radius * _fibonacci_dirs(n))
    return np.vstack(shells)


def _fibonacci_dirs(n: int) -> np.ndarray:
    """``n`` near-uniform unit vectors (n, 3) on the sphere (Fibonacci lattice)."""
    k = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * k / n)
    th = math.pi * (1 + 5**0.5) * k
    return np.column_stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)])


def _loads(fm: WristForceModel, pts: np.ndarray, quats: np.ndarray, EI_per_E: float) -> np.ndarray:
    pred = fm.predict(pts, quats)
    load = np.abs(np.asarray(pred.force_in_sensor_over_EI)).max(axis=1) * EI_per_E  # per unit E [N/Pa]
    return np.where(pred.ok, load, np.inf)


def evaluate(cfg: ExperimentConfig, model: BranchModel, max_extension: float = MAX_EXTENSION) -> Placement:
    """Loads per unit E of one placement (rules (a) and (c))."""
    base, L = np.array(cfg.scene.branch_base_in_base_m), cfg.branch.grasp_arc_length_m
    key = (tuple(base.round(4).tolist()), L)
    pts = np.array([*cfg.campaign.starts_m, cfg.campaign.goal_m])
    ext = np.linalg.norm(pts - base, axis=1) / L
    if ext.max() > max_extension or (pts[:, 2] <= base[2]).any():
        return Placement(*key, False, f"extension {ext.max():.2f} > {max_extension} or below the base")
    swing = swing_deg(pts[:-1], pts[-1], base)
    if swing.max() > MAX_SWING_DEG:
        return Placement(*key, False, f"swing {swing.max():.0f} deg > {MAX_SWING_DEG}")
    try:
        task: TaskGeometry = build_task(cfg, model)
    except Exception as err:  # noqa: BLE001 (a placement the model cannot solve is just not a candidate)
        return Placement(*key, False, f"no task: {err}")
    # The paper's zones (straight-rest model): the goal must be safe for the informed planners; a start in
    # the caution zone is allowed (the planner leaves it downhill) but counted.
    zones = [model.solve(float(np.hypot(*(p - base)[:2])), float((p - base)[2]), L).zone for p in pts]
    if zones[-1] != "safe" or "risky" in zones:
        return Placement(*key, False, f"zones {zones}")
    EI_per_E = cfg.branch.bending_stiffness_n_m2 / cfg.branch.youngs_modulus_pa
    goal = np.array(cfg.campaign.goal_m)
    ball = goal_ball_points(goal, cfg.planner.goal_radius_m)
    gmin, gcen, speak = [], [], []
    for st in task.starts:
        fm = WristForceModel(
            model, base, L, clamped=cfg.branch.grasp == "clamped", rest_coeffs=st.rest.rest_coeffs
        )
        g = _loads(fm, ball, np.tile(st.quat_goal_xyzw, (len(ball), 1)), EI_per_E)
        gmin.append(float(g.min()))
        gcen.append(float(g[0]))
        seg = straight_to_region(st.rest.p_start_in_base, goal, cfg.planner.goal_radius_m)
        q = slerp_along_path(seg, st.rest.quat_start_xyzw, st.quat_goal_xyzw)
        speak.append(float(_loads(fm, seg, q, EI_per_E).max()))
    bound = cfg.sensing.threshold_n
    e_a = (bound - MARGIN_N) / max(gmin)
    e_c_min = INFORMED_BAND_N[0] / sorted(speak)[-3]
    e_c_max = INFORMED_BAND_N[1] / max(speak)
    return Placement(
        *key,
        True,
        "",
        tuple(gmin),
        tuple(gcen),
        tuple(speak),
        e_a,
        e_c_min,
        e_c_max,
        sum(z == "safe" for z in zones[:-1]),
        float(ext.max()),
        float(swing.max()),
        max(math.degrees(quat_angle_rad(st.rest.quat_start_xyzw, st.quat_goal_xyzw)) for st in task.starts),
    )


def plan_peaks(cfg: ExperimentConfig, model: BranchModel, seeds: list[int]) -> np.ndarray:
    """Predicted peak load per unit E of informed plans (starts x seeds) [N/Pa], each up to where it enters
    the goal region (a trial stops there). Seeds are not the campaign's."""
    from branchbench.experiment.rig import TrialRig

    rig = TrialRig(cfg, model)
    base, L = np.array(cfg.scene.branch_base_in_base_m), cfg.branch.grasp_arc_length_m
    goal, R = np.array(cfg.campaign.goal_m), cfg.planner.goal_radius_m
    EI_per_E = cfg.branch.bending_stiffness_n_m2 / cfg.branch.youngs_modulus_pa
    out = np.full((len(rig.task.starts), len(seeds)), np.nan)
    for i, st in enumerate(rig.task.starts):
        planner = rig.kit(st).planners["informed"]
        fm = WristForceModel(
            model, base, L, clamped=cfg.branch.grasp == "clamped", rest_coeffs=st.rest.rest_coeffs
        )
        for j, seed in enumerate(seeds):
            plan = planner.plan(
                st.rest.p_start_in_base,
                st.rest.quat_start_xyzw,
                np.random.default_rng(seed),
                quat_goal_xyzw=st.quat_goal_xyzw,
            )
            p, q = np.asarray(plan.p_grasp_in_base), np.asarray(plan.quat_xyzw)
            inside = np.flatnonzero(np.linalg.norm(p - goal, axis=1) <= R)
            stop = int(inside[0]) + 1 if len(inside) else len(p)
            out[i, j] = _loads(fm, p[:stop], q[:stop], EI_per_E).max()
    return out


def plan_window(placement: Placement, peaks: np.ndarray, bound: float) -> dict[str, float]:
    """E window of rule (c) on plans: the 3rd-largest per-start median peak at 40 N, 90 % of plans < 60 N."""
    med = np.sort(np.median(peaks, axis=1))
    e_c_min = INFORMED_BAND_N[0] / med[-3]
    e_c_max = INFORMED_BAND_N[1] / float(np.quantile(peaks, 0.9))
    e_a = (bound - MARGIN_N) / max(placement.goal_min_per_E)
    return {"e_max_a": e_a, "e_min_c": e_c_min, "e_max_c": e_c_max, "window": min(e_a, e_c_max) / e_c_min}


def search(cfg: ExperimentConfig, grid: dict[str, list[float]], max_extension: float) -> list[Placement]:
    model = BranchModel(cfg.model)
    out = []
    combos = list(itertools.product(grid["x"], grid["y"], grid["z"], grid["L"]))
    t0 = time.perf_counter()
    for i, (x, y, z, L) in enumerate(combos, 1):
        c = with_overrides(cfg, {"scene.branch_base_in_base_m": [x, y, z], "branch.grasp_arc_length_m": L})
        out.append(evaluate(c, model, max_extension))
        if i % 25 == 0:
            print(f"  {i}/{len(combos)} placements, {time.perf_counter() - t0:.0f} s", flush=True)
    return out


def report(placements: list[Placement], top: int = 12) -> None:
    good = sorted((p for p in placements if p.ok), key=lambda p: -p.window)
    print(
        f"{len(good)} solvable placements of {len(placements)}; window >= 1 (a and c together): "
        f"{sum(p.window >= 1 for p in good)}"
    )
    for p in good[:top]:
        print(
            f"base {p.base} L {p.length_m} (safe starts {p.safe_starts}, extension {p.max_extension:.2f}, "
            f"swing {p.max_swing_deg:.0f} deg, rotation {p.max_rotation_deg:.0f} deg): "
            f"window {p.window:.2f}  E_a <= {p.e_max_a / 1e9:.2f} GPa, "
            f"E_c in [{p.e_min_c / 1e9:.2f}, {p.e_max_c / 1e9:.2f}] GPa; per GPa: goal min "
            f"{[round(v * 1e9, 1) for v in p.goal_min_per_E]}, segment peak "
            f"{[round(v * 1e9, 1) for v in p.segment_peak_per_E]}"
        )


# ------------------------------------------------------------------------------------ simulation check
def _straight(sim, st, end: np.ndarray, cfg: ExperimentConfig, goal_stop: bool):  # noqa: ANN001, ANN202
    sim.reset_to_start(st.rest.p_start_in_base, st.rest.quat_start_xyzw)
    path = np.linspace(st.rest.p_start_in_base, end, 25)
    quats = slerp_along_path(path, st.rest.quat_start_xyzw, st.quat_goal_xyzw)
    goal = np.array(cfg.campaign.goal_m) if goal_stop else None
    return sim.follow(path, quats, time_limit_s=120.0, goal_m=goal, goal_radius_m=cfg.planner.goal_radius_m)


def _region_probe(rig, st, cfg: ExperimentConfig, n_best: int = 6) -> np.ndarray:  # noqa: ANN001
    """Goal-region points to check in the simulation: the model's ``n_best`` least-loaded of the full probe
    (the boundary's, in practice), plus every third interior point of it (the model is good to ~10 %, so
    its minimum is near the true one)."""
    goal, R = np.array(cfg.campaign.goal_m), cfg.planner.goal_radius_m
    ball = goal_ball_points(goal, R)
    base, L = st.rest.base_in_base_m, cfg.branch.grasp_arc_length_m  # the start's pot (branch.placement)
    fm = WristForceModel(
        rig.model, base, L, clamped=cfg.branch.grasp == "clamped", rest_coeffs=st.rest.rest_coeffs
    )
    loads = _loads(fm, ball, np.tile(st.quat_goal_xyzw, (len(ball), 1)), 1.0)
    pick = sorted(set(np.argsort(loads)[:n_best].tolist()) | set(range(1, 49, 3)))
    return ball[pick]


def confirm(cfg: ExperimentConfig, plan_seed: int, plans: int) -> list[dict[str, float]]:
    """Rules (a)-(c) in the simulation, per start (README's calibration table)."""
    from branchbench.experiment.rig import TrialRig
    from branchbench.experiment.trial_spec import TrialSpec, trial_seed

    rig = TrialRig(cfg)
    goal = np.array(cfg.campaign.goal_m)
    L = cfg.branch.grasp_arc_length_m
    rows = []
    for st in rig.task.starts:
        base = st.rest.base_in_base_m
        sim = rig.simulation(st)
        state = sim.reset_to_start(st.rest.p_start_in_base, st.rest.quat_start_xyzw)
        seg = _straight(sim, st, goal, cfg, goal_stop=True)
        centre = _straight(sim, st, goal, cfg, goal_stop=False)
        region = [_straight(sim, st, p, cfg, goal_stop=False) for p in _region_probe(rig, st, cfg)]
        least = min(float(np.abs(r.force_n[-1]).max()) for r in region if r.status == "done")
        out = goal + (goal - base) / np.linalg.norm(goal - base) * 0.25 * L
        pull = _straight(sim, st, out, cfg, goal_stop=False)
        slip_at = float(np.linalg.norm(pull.p_grasp_in_base - base) - L)
        informed, replans, routes = [], [], []
        for k in range(plans):
            seed = trial_seed(plan_seed, st.rest.start, k + 1)
            r = rig.run(TrialSpec("informed", st.rest.start, k + 1, seed))
            informed.append(max(r.peak_fx_n, r.peak_fy_n, r.peak_fz_n))
            fa = rig.run(TrialSpec("force-aware", st.rest.start, k + 1, seed))
            replans.append(fa.replans)
            routes.append(fa.route_changes)
        rows.append(
            {
                "start": st.rest.start,
                "start_force_n": float(state.grasp_force_true_n),
                "segment_peak_n": float(np.abs(seg.force_n).max()),
                "goal_centre_load_n": float(np.abs(centre.force_n[-1]).max()),
                "goal_region_least_load_n": least,
                "slipped_beyond_reach_m": slip_at if pull.slipped else math.nan,
                "informed_peak_median_n": float(np.median(informed)),
                "informed_peak_max_n": float(np.max(informed)),
                "force_aware_replans_median": float(np.median(replans)),
                "force_aware_route_changes_median": float(np.median(routes)),
            }
        )
        print(rows[-1], flush=True)
    worst = max(r["goal_region_least_load_n"] for r in rows)
    e_a = cfg.branch.youngs_modulus_pa * (cfg.sensing.threshold_n - MARGIN_N) / worst
    print(f"rule (a) in the simulation: E <= {e_a / 1e9:.3f} GPa (loads scale with E)")
    return rows


def moved_pot_search(cfg: ExperimentConfig) -> list[dict[str, object]]:
    """``branch.placement = "moved-pot"`` (issue 16, item 5): one branch, the natural shape of start r,
    its pot moved so that it is at rest at each start. Per r, the model's least goal-region load at each
    start (the boundary probe, at the goal orientation, at the config's EI). A branch passes rule (a) when
    every start's least load is at least MARGIN_N under the bound."""
    from branchbench.errors import BranchbenchError
    from branchbench.experiment.task import build_task

    model = BranchModel(cfg.model)
    starts = cfg.campaign.starts_m
    goal, R, L = np.array(cfg.campaign.goal_m), cfg.planner.goal_radius_m, cfg.branch.grasp_arc_length_m
    rows: list[dict[str, object]] = []
    for r in range(len(starts)):
        c = with_overrides(cfg, {"branch.placement": "moved-pot", "branch.moved_pot_shape_start": r + 1})
        try:
            task = build_task(c, model)
        except BranchbenchError as err:
            rows.append({"shape_of_start": r + 1, "passes_a": False, "why": str(err)})
            print(rows[-1], flush=True)
            continue
        least = []
        for st in task.starts:
            fm = WristForceModel(
                model, st.rest.base_in_base_m, L, clamped=True, rest_coeffs=st.rest.rest_coeffs
            )
            ball = goal_ball_points(goal, R)
            loads = _loads(
                fm, ball, np.tile(st.quat_goal_xyzw, (len(ball), 1)), cfg.branch.bending_stiffness_n_m2
            )
            least.append(float(loads.min()))
        worst = max(least)
        ok = worst <= cfg.sensing.threshold_n - MARGIN_N
        rows.append({"shape_of_start": r + 1, "passes_a": ok, "least_goal_load_n": least, "worst_n": worst})
        print(rows[-1], flush=True)
    return rows


def zones_vs_force(cfg: ExperimentConfig) -> dict[str, dict[str, float]]:
    """The paper's zones against the model's force over its dense map (the straight-rest model, this
    branch's L and EI): the median and quartiles of |F| per zone [N]. Zones sort the shape, not the force."""
    from branchbench.model.safety_map import load_or_build_dense_map
    from branchbench.model.zones import Zone

    dense = load_or_build_dense_map(BranchModel(cfg.model))
    L, EI = cfg.branch.grasp_arc_length_m, cfg.branch.bending_stiffness_n_m2
    f = np.linalg.norm(np.asarray(dense.force_hat), axis=2) * EI / L**2
    out = {}
    for zone in (Zone.SAFE, Zone.CAUTION):
        v = f[(np.asarray(dense.zones) == int(zone)) & np.isfinite(f)]
        q1, q2, q3 = np.quantile(v, [0.25, 0.5, 0.75])
        out[zone.name.lower()] = {
            "nodes": int(v.size),
            "median_n": float(q2),
            "q25_n": float(q1),
            "q75_n": float(q3),
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="configs/paper.toml")
    ap.add_argument("--x", default="0.35,0.45,0.55,0.65")
    ap.add_argument("--y", default="-0.3,-0.15,0.0,0.15")
    ap.add_argument("--z", default="-0.9,-0.6,-0.3")
    ap.add_argument("--L", default="1.0,1.2,1.4")
    ap.add_argument("--max-extension", type=float, default=MAX_EXTENSION)
    ap.add_argument("--plans", type=int, default=0, help="informed plans per start for the top placements")
    ap.add_argument("--plan-seed", type=int, default=7001, help="first plan seed (not the campaign's)")
    ap.add_argument("--top", type=int, default=12)
    ap.add_argument("--confirm", action="store_true", help="check the config itself in the simulation")
    ap.add_argument("--moved-pot", action="store_true", help="search one branch at every start (item 5)")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    cfg = with_default_cache(load_config(args.config), RESULTS)
    if args.moved_pot:
        rows = moved_pot_search(cfg)
        if args.out:
            args.out.mkdir(parents=True, exist_ok=True)
            (args.out / "moved_pot.json").write_text(json.dumps(rows, indent=1) + "\n")
        return
    if args.confirm:
        rows = confirm(cfg, args.plan_seed, max(args.plans, 1))
        zones = zones_vs_force(cfg)
        print("zones against force (dense map, straight-rest model):", zones)
        if args.out:
            args.out.mkdir(parents=True, exist_ok=True)
            record = {"config": str(args.config), "plan_seed": args.plan_seed, "starts": rows, "zones": zones}
            (args.out / "confirm.json").write_text(json.dumps(record, indent=1) + "\n")
        return
    grid = {k: [float(v) for v in getattr(args, k).split(",")] for k in ("x", "y", "z", "L")}
    placements = search(cfg, grid, args.max_extension)
    report(placements, args.top)
    if args.plans:
        seeds = list(range(args.plan_seed, args.plan_seed + args.plans))
        good = sorted((p for p in placements if p.ok), key=lambda p: -p.window)[: args.top]
        model = BranchModel(cfg.model)
        print(f"informed plans, seeds {seeds[0]}..{seeds[-1]}:")
        for p in good:
            c = with_overrides(
                cfg, {"scene.branch_base_in_base_m": list(p.base), "branch.grasp_arc_length_m": p.length_m}
            )
            peaks = plan_peaks(c, model, seeds)
            w = plan_window(p, peaks, cfg.sensing.threshold_n)
            print(
                f"base {p.base} L {p.length_m}: plan window {w['window']:.2f}, "
                f"E_a <= {w['e_max_a'] / 1e9:.2f}, "
                f"E_c in [{w['e_min_c'] / 1e9:.2f}, {w['e_max_c'] / 1e9:.2f}] GPa; median plan peak per GPa "
                f"{np.round(np.median(peaks, axis=1) * 1e9, 1).tolist()}"
            )
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        rows = [p.__dict__ | {"window": p.window if p.ok else None} for p in placements]
        (args.out / "placements.json").write_text(json.dumps(rows, indent=1, default=float))


if __name__ == "__main__":
    main()
