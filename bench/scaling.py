"""Plan and replan cost against the number of corners: paper mode, optimal mode and toppra
on the same seeded random chains (2 to 500 corners).

    python bench/scaling.py [--sizes 2,5,10,20,50,100,200,500] [--runs 5] [--replans 40]
        [--toppra-runs 1] [--grid-per-corner 100] [--png out/scaling.png]

Per size: one chain (turns of 10-150 degrees of random sign, lines of 0.3-1.5 m, seeded by its
size).  ``plan``: p50 over ``--runs`` plans from rest (at least 100 / n: a short chain's
sub-millisecond plans need more samples for a stable median) with the Planner's curve caches
cleared before each (every corner new to the planner, as to toppra).  ``replan``: p50 (and
p90) of ``--replans`` replans of that plan at random times (5-95 % of its duration, mid-line
or mid-curve), re-sending the remaining way-points (a goal update), each on the plan's own
record (planner/reuse.py) and with the plan's corners in the planner's caches (the plan is
made again, untimed, before its replans: the other mode's plans cleared them); a replan the
planner refuses (at speed too close to a sharp corner) is counted, not timed.  toppra:
TOPP-RA on the optimal plan's path (wheel space, as bench/optimal_bench.py),
``--grid-per-corner`` grid points per corner of each piece between rest points (at least
that many per piece), p50 of ``--toppra-runs`` (at least 20 / n).
Every size is measured in each of ``--passes`` passes over the sizes (default 2), and each
series keeps its least p50 over them: a slow spell of a shared machine (seconds long) then
has to fall on a size in both passes, tens of seconds apart, to show in its figure or in a
ratio.  Within a pass each mode's plans, its replans and toppra's runs are timed in a block
of their own (a paper plan before each optimal one, as this bench once took them, left the
optimal plan the CPU caches the paper plan had filled: 0.27 against 0.33 ms on the 2-corner
chain), after a few untimed plans and replans of a small chain per mode (the first plans of
a process run slower).  Then per series the least-squares line T = a + b n over the sizes
(b: ms per corner, with its standard error; the replan fit uses the sizes from 10 on) and the
ratios, as a table, and a plot (``--png``).

Then dense paths, as Nav2's planners give them: ``--dense`` seeded routes of 400 poses (a
smooth random route through 8 control points, a pose every 2.5-5 cm, 2 mm of noise),
simplified (planner.waypoints.simplify) at each ``--tolerances`` and planned from rest with
every corner new: p50 of simplify + plan per mode, the corners left and the largest distance
of an input pose from the simplified polyline (must be at most the tolerance).
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from pathlib import Path

import numpy as np

from twr.planner import Planner, PlanOptions, StartState, load_robot
from twr.planner.errors import PlannerError
from twr.planner.optimal import path_chains
from twr.planner.toppra_adapter import duration, toppra_profile
from twr.planner.waypoints import polyline_from_turns, simplify

MODES = ("paper", "optimal")


def chain(n: int) -> np.ndarray:
    """n corners of 10-150 degrees (random sign), lines 0.3-1.5 m, seeded by n."""
    rng = np.random.default_rng(1000 + n)
    turns = list(rng.uniform(10.0, 150.0, n) * rng.choice([-1.0, 1.0], n))
    return polyline_from_turns(turns, list(rng.uniform(0.3, 1.5, n + 1)))


def dense_route(seed: int, poses: int = 400) -> np.ndarray:
    """A global planner's path: ``poses`` poses 2.5-5 cm apart along a smooth random route."""
    from scipy.interpolate import CubicSpline

    rng = np.random.default_rng(seed)
    spacing = rng.uniform(0.025, 0.05)
    ctrl = np.cumsum(rng.uniform(-1.0, 1.0, (8, 2)) + [2.0, 0.0], axis=0)
    spline = CubicSpline(np.linspace(0.0, 1.0, len(ctrl)), ctrl)
    fine = spline(np.linspace(0.0, 1.0, 20 * poses))
    arc = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(fine, axis=0).T))))
    at = np.arange(poses) * min(spacing, arc[-1] / (poses - 1))
    xy = np.column_stack((np.interp(at, arc, fine[:, 0]), np.interp(at, arc, fine[:, 1])))
    return xy + 0.002 * rng.standard_normal(xy.shape)


def measure_dense(planner: Planner, seed: int, tol: float, runs: int) -> dict:
    from shapely.geometry import LineString, Point

    dense = dense_route(seed)
    start = StartState(tuple(dense[0]), math.atan2(*(dense[5] - dense[0])[::-1]), 0.0)
    row = {"seed": seed, "tol": tol, "poses": len(dense)}
    for mode in MODES:
        times = []
        for _ in range(runs):
            planner.curve_cache.clear()
            planner.retime_cache.clear_curves()
            t0 = time.perf_counter()
            pts = simplify(dense, tol)
            planner.plan(start, pts[1:], PlanOptions(mode=mode))
            times.append(time.perf_counter() - t0)
        row[mode] = p50(times)
    line = LineString(pts)
    row["corners"] = len(pts) - 2
    row["deviation"] = max(line.distance(Point(p)) for p in dense)
    return row


def dense_table(rows: list[dict]) -> str:
    head = (f"{'seed':>4} {'tol [m]':>7} {'poses':>5} {'corners':>7} {'max dev [m]':>11} | "
            f"{'paper [ms]':>10} {'optimal [ms]':>12}")
    out = [head, "-" * len(head)]
    for r in rows:
        ok = "" if r["deviation"] <= r["tol"] * (1 + 1e-9) else "  (beyond the tolerance)"
        out.append(f"{r['seed']:>4} {r['tol']:>7.3f} {r['poses']:>5} {r['corners']:>7} "
                   f"{r['deviation']:>11.4f} | {r['paper']:>10.2f} {r['optimal']:>12.2f}{ok}")
    worst = {m: max(r[m] for r in rows) for m in MODES}
    out.append(f"worst p50: paper {worst['paper']:.2f} ms, optimal {worst['optimal']:.2f} ms "
               "(simplify + plan, every corner new)")
    return "\n".join(out)


def p50(samples: list[float]) -> float:
    return 1e3 * statistics.median(samples)


def p90(samples: list[float]) -> float:
    return 1e3 * float(np.percentile(samples, 90))


def fit(ns: list[int], ms: list[float]) -> tuple[float, float, float]:
    """(a, b, stderr of b) of the least-squares line ms = a + b n."""
    x = np.asarray(ns, dtype=float)
    y = np.asarray(ms, dtype=float)
    A = np.stack((np.ones_like(x), x), axis=1)
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    a, b = (float(c) for c in coef)
    dof = len(x) - 2
    if dof <= 0:
        return a, b, math.nan
    s2 = float(np.sum((y - A @ coef) ** 2)) / dof
    return a, b, math.sqrt(s2 / float(np.sum((x - x.mean()) ** 2)))


def toppra_solver(planner: Planner, traj, per_corner: int):
    """TOPP-RA on ``traj``'s path, per_corner grid points per corner of each piece."""
    v0 = float(traj.sample(0.0).v[0])
    v1 = float(traj.sample(traj.duration).v[0])
    pieces = path_chains(planner.model, traj.segments, v0, v1)
    model = planner.model

    def solve() -> tuple[float, int]:
        total, points = 0.0, 0
        for path, kinds in pieces:
            n = per_corner * max(1, sum(kinds))
            out = toppra_profile(model, lambda ss, p=path: p.zeta(ss)[0],
                                 lambda ss, p=path: p.zeta(ss)[1], path.length, n,
                                 path.sd0, path.sd1)
            total += duration(out[0], out[1]) if out is not None else math.nan
            points += n
        return total, points

    return solve


def measure(planner: Planner, n: int, args) -> dict:
    pts = chain(n)
    opts = {mode: PlanOptions(mode=mode) for mode in MODES}
    start = StartState((0.0, 0.0), 0.0, 0.0)
    plans: dict[str, list[float]] = {m: [] for m in MODES}
    trajs = {}
    for mode in MODES:
        for _ in range(max(args.runs, 100 // n)):
            planner.curve_cache.clear()
            planner.retime_cache.clear_curves()
            t0 = time.perf_counter()
            trajs[mode] = planner.plan(start, pts[1:], opts[mode])
            plans[mode].append(time.perf_counter() - t0)
    row = {"n": n, "segments": len(trajs["optimal"].segments)}
    rng = np.random.default_rng(n)
    fracs = rng.uniform(0.05, 0.95, args.replans)
    replans: dict[str, list[float]] = {m: [] for m in MODES}
    refused = dict.fromkeys(MODES, 0)
    for mode in MODES:
        # The plan again, untimed: its corners in the caches as right after planning it (the
        # other mode's plans above cleared them), as a replan of a plan just made meets them.
        trajs[mode] = planner.plan(start, pts[1:], opts[mode])
        for frac in fracs.tolist():
            cur = trajs[mode]
            t = frac * cur.duration
            k = cur.segments[cur.segment_index(t)].target
            rest = pts[1:][max(k, 0):]
            t0 = time.perf_counter()
            try:
                planner.replan(cur, t, rest, opts[mode])
            except PlannerError:  # (at speed too close to a sharp corner: refused)
                refused[mode] += 1
                continue
            replans[mode].append(time.perf_counter() - t0)
    solve = toppra_solver(planner, trajs["optimal"], args.grid_per_corner)
    tops = []
    for _ in range(max(args.toppra_runs, 20 // n)):
        t0 = time.perf_counter()
        T_top, points = solve()
        tops.append(time.perf_counter() - t0)
    for mode in MODES:
        row[f"{mode}_plan"] = p50(plans[mode])
        row[f"{mode}_replan"] = p50(replans[mode])
        row[f"{mode}_replan90"] = p90(replans[mode])
    row["refused"] = sum(refused.values())
    row["toppra"] = p50(tops)
    row["toppra_points"] = points
    row["T_opt"] = trajs["optimal"].duration
    row["T_toppra"] = T_top
    return row


TIMES = ("paper_plan", "optimal_plan", "paper_replan", "optimal_replan", "paper_replan90",
         "optimal_replan90", "toppra")  # (the timed series of a row, in ms)


def best_of(passes: list[dict]) -> dict:
    """One size's row from its passes: each series' least p50 (p90) over them, the refused
    replans of all; the plans themselves are the same in every pass."""
    row = dict(passes[0])
    for key in TIMES:
        row[key] = min(p[key] for p in passes)
    row["refused"] = sum(p["refused"] for p in passes)
    return row


def table(rows: list[dict]) -> str:
    head = (f"{'corners':>7} {'segs':>5} | {'paper plan':>10} {'replan':>7} {'p90':>6} | "
            f"{'opt. plan':>9} {'replan':>7} {'p90':>6} | {'toppra':>9} {'grid':>6} | "
            f"{'toppra/opt':>10} {'opt/paper':>9}")
    out = [head, "-" * len(head)]
    for r in rows:
        out.append(
            f"{r['n']:>7} {r['segments']:>5} | {r['paper_plan']:>10.3f} {r['paper_replan']:>7.3f} "
            f"{r['paper_replan90']:>6.3f} | {r['optimal_plan']:>9.3f} "
            f"{r['optimal_replan']:>7.3f} {r['optimal_replan90']:>6.3f} | {r['toppra']:>9.1f} "
            f"{r['toppra_points']:>6} | {r['toppra'] / r['optimal_plan']:>9.1f}x "
            f"{r['optimal_plan'] / r['paper_plan']:>9.2f}")
    return "\n".join(out)


def fits(rows: list[dict]) -> tuple[str, dict]:
    ns = [r["n"] for r in rows]
    flat = [i for i, n in enumerate(ns) if n >= 10]
    series = [
        ("paper plan", "paper_plan", range(len(rows))),
        ("paper replan (n >= 10)", "paper_replan", flat),
        ("optimal plan", "optimal_plan", range(len(rows))),
        ("optimal replan (n >= 10)", "optimal_replan", flat),
        ("toppra", "toppra", range(len(rows))),
    ]
    lines = [f"{'fit: T = a + b n':<26} {'a [ms]':>9} {'b [ms/corner]':>14} {'+-':>8}"]
    out = {}
    for name, key, idx in series:
        idx = list(idx)
        if len(idx) < 2:
            continue
        a, b, err = fit([ns[i] for i in idx], [rows[i][key] for i in idx])
        out[key] = (a, b, err)
        lines.append(f"{name:<26} {a:>9.3f} {b:>14.4f} {err:>8.4f}")
    if "toppra" in out and "optimal_plan" in out:
        top, opt, pap = out["toppra"][1], out["optimal_plan"][1], out["paper_plan"][1]
        lines.append(f"slope ratio toppra / optimal plan: {top / opt:.1f}x; "
                     f"optimal / paper plan: {opt / pap:.2f}")
    ratios = [r["toppra"] / r["optimal_plan"] for r in rows]
    lines.append(f"toppra / optimal plan per path: min {min(ratios):.1f}x, max {max(ratios):.1f}x "
                 f"({sum(x >= 20 for x in ratios)} of {len(ratios)} paths >= 20x)")
    return "\n".join(lines), out


def plot(rows: list[dict], fitted: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ns = np.array([r["n"] for r in rows], dtype=float)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for ax, log in zip(axes, (False, True), strict=True):
        for key, label, style in (
            ("paper_plan", "paper plan", "C0-o"), ("paper_replan", "paper replan", "C0--s"),
            ("optimal_plan", "optimal plan", "C1-o"), ("optimal_replan", "optimal replan", "C1--s"),
            ("toppra", "toppra", "C2-^"),
        ):
            ax.plot(ns, [r[key] for r in rows], style, label=label, ms=4)
        ax.set_xlabel("corners")
        ax.set_ylabel("p50 [ms]")
        if log:
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_title("log-log")
        else:
            ax.set_title("plan and replan cost against the number of corners")
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="2,5,10,20,50,100,200,500")
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--replans", type=int, default=40)
    parser.add_argument("--toppra-runs", type=int, default=1)
    parser.add_argument("--grid-per-corner", type=int, default=100)
    parser.add_argument("--passes", type=int, default=2,
                        help="passes over the sizes; each series keeps its least p50")
    parser.add_argument("--png", type=Path, default=Path("out/scaling.png"))
    parser.add_argument("--dense", type=int, default=5, help="dense routes (0: none)")
    parser.add_argument("--tolerances", default="0.02,0.05", help="simplify tolerances [m]")
    args = parser.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",") if s]
    planner = Planner(load_robot())
    # The first plans of a process run slower (the interpreter specialises the code it runs
    # often, the allocator grows): each mode plans and replans a small chain a few times,
    # untimed, as a running planner has; toppra's first call imports and sets it up (about
    # 0.5 s).  Every timed plan still meets its corners for the first time (caches cleared).
    pts = chain(5)
    for mode in MODES:
        for _ in range(3):
            planner.curve_cache.clear()
            planner.retime_cache.clear_curves()
            warm = planner.plan(StartState(), pts[1:], PlanOptions(mode=mode))
            planner.replan(warm, 0.5 * warm.duration, pts[3:], PlanOptions(mode=mode))
    toppra_solver(planner, warm, 20)()
    # Pass by pass over every size (a size's measurements tens of seconds apart).
    passes = [[measure(planner, n, args) for n in sizes] for _ in range(args.passes)]
    rows = [best_of([p[i] for p in passes]) for i in range(len(sizes))]
    print(f"p50 times in ms (each the least of {args.passes} passes); plans with every corner "
          "new (caches cleared), replans warm on the plan's record; toppra at "
          f"{args.grid_per_corner} grid points per corner")
    print(table(rows))
    refused = sum(r["refused"] for r in rows)
    if refused:
        print(f"({refused} of {len(rows) * 2 * args.replans * args.passes} replans refused, too "
              "close to a sharp corner at speed: not timed)")
    print()
    text, fitted = fits(rows)
    print(text)
    plot(rows, fitted, args.png)
    if args.dense:
        tols = [float(t) for t in args.tolerances.split(",") if t]
        dense = [measure_dense(planner, seed, tol, args.runs)
                 for seed in range(args.dense) for tol in tols]
        print()
        print("dense paths (400 poses 2.5-5 cm apart), simplified and planned from rest:")
        print(dense_table(dense))
    print(f"plot: {args.png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
