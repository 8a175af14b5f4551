"""Benchmark of the "optimal" timing mode against paper mode, the exact reference solver and
toppra, on the same paths: Cases I-III (executed with their replans) and seeded random chains.

    python bench/optimal_bench.py [--chains 20] [--runs 30] [--ref-runs 5] [--replan-runs 1000]
        [--out out]

Writes ``<out>/optimal_bench.md`` (tables) and ``<out>/optimal_bench.png`` (plots) and prints
the markdown.  Per row: T_ref (planner/reference.py on a dense grid), T_paper/T_ref,
T_optimal/T_ref, Rbar_p of both modes, whether each plan passes the limit check of
tests/test_timing.py, and the p50 compute time of paper mode, optimal mode, the reference
solver and toppra (wheel-space path, 100 and 400 grid points, TOPP-RA with the viscous
friction that it can only model as a b(s) sd^2 term), with toppra's torque excess under the
real model.  Then the paper's Fig. 18 comparison on a straight line.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from twr.planner import Planner, PlanOptions, StartState, Trajectory, load_robot
from twr.planner.model import DiffDriveModel
from twr.planner.optimal import ChainPath, path_chains, reference_time
from twr.planner.scenario import load_case, run_scenario
from twr.planner.toppra_adapter import duration, toppra_profile
from twr.planner.waypoints import polyline_from_turns

PAPER_FIG18 = {"t_ratio": 0.137, "rbar_tau_tvp": 0.625, "rbar_tau_opt": 1.0}
PAPER_CASE_I_MS = 6.0


# ---------------------------------------------------------------------- helpers
def seeded_chain(seed: int) -> tuple[np.ndarray, list[float]]:
    """1-3 turns of 10-170 deg (random sign), lines 0.2-2 m."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 4))
    turns = list(rng.uniform(10.0, 170.0, n) * rng.choice([-1.0, 1.0], n))
    lengths = list(rng.uniform(0.2, 2.0, n + 1))
    return polyline_from_turns(turns, lengths), turns


def feasible(traj: Trajectory, rate: float = 4000.0) -> bool:
    """tests/test_timing.py check_limits: |qd| <= qd_max (1 + 1e-6), |tau| from
    finite-difference qdd <= tau_max (1 + 1e-3)."""
    model = traj.model
    smp = traj.sample_uniform(rate)
    if np.any(np.abs(smp.qd) > model.qd_max * (1 + 1e-6)):
        return False
    tau = model.inverse_dynamics(smp.qd, np.gradient(smp.qd, smp.t, axis=0))
    return bool(np.max(np.abs(tau) / model.tau_max) <= 1 + 1e-3)


def boundary_speeds(traj: Trajectory) -> tuple[float, float]:
    return float(traj.sample(0.0).v[0]), float(traj.sample(traj.duration).v[0])


# ---------------------------------------------------------------------- toppra
def toppra_solve(model: DiffDriveModel, path: ChainPath, n: int) -> tuple[float, float]:
    """(T, max |tau| / tau_max - 1 under the real model) of TOPP-RA on the wheel-space path
    q'(sigma) = J^-1 zeta'(sigma), with inv_dyn = M qdd + Coriolis(qd) + fv qd."""
    out = toppra_profile(
        model, lambda ss: path.zeta(ss)[0], lambda ss: path.zeta(ss)[1], path.length, n,
        path.sd0, path.sd1,
    )
    if out is None:
        return math.nan, math.nan
    grid, sd, sdd = out
    T = duration(grid, sd)
    tau = model.tau_max
    m, b, c, _ = path.coeffs(grid)
    t0 = m[:-1] * sdd[:, None] + b[:-1] * (sd[:-1] ** 2)[:, None] + c[:-1] * sd[:-1, None]
    t1 = m[1:] * sdd[:, None] + b[1:] * (sd[1:] ** 2)[:, None] + c[1:] * sd[1:, None]
    excess = max(np.max(np.abs(t0) / tau), np.max(np.abs(t1) / tau)) - 1.0
    return T, float(excess)


def toppra_solver(model: DiffDriveModel, traj: Trajectory, n: int):
    """toppra on ``traj``'s path at ``n`` grid points: a callable -> (T, torque excess)."""
    v0, v1 = boundary_speeds(traj)
    chains = path_chains(model, traj.segments, v0, v1)

    def solve():
        out = [toppra_solve(model, p, n) for p, _ in chains]
        return sum(o[0] for o in out), max(o[1] for o in out)

    return solve


def timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


# ---------------------------------------------------------------------- rows
def row_for(
    name: str, paper: Trajectory, opt: Trajectory, paper_sample, opt_sample, args, model
) -> dict:
    """One row.  ``paper_sample()`` / ``opt_sample()`` plan once and return the planning
    time.  The planner's and toppra's timings are taken in turns (args.ref_runs rounds of
    runs/ref_runs plans of each mode, one toppra solve at 100 and at 400 points, one
    reference solve), so that a machine whose speed drifts during the run (shared, or a
    virtual machine) skews both sides of a ratio alike."""
    v0, v1 = boundary_speeds(opt)
    T_ref = reference_time(model, opt.segments, v0, v1)
    pv0, pv1 = boundary_speeds(paper)
    same = [s.geometry.to_dict() for s in paper.segments] == [
        s.geometry.to_dict() for s in opt.segments
    ]
    T_ref_paper = T_ref if same else reference_time(model, paper.segments, pv0, pv1)
    solvers = {n: toppra_solver(model, opt, n) for n in (100, 400)}
    first = {n: solve() for n, solve in solvers.items()}  # T and excess; warms toppra
    per_round = max(1, args.runs // args.ref_runs)
    samples: dict[str, list[float]] = {k: [] for k in ("paper", "opt", "ref", "tp100", "tp400")}
    for _ in range(args.ref_runs):
        samples["opt"] += [opt_sample() for _ in range(per_round)]
        samples["paper"] += [paper_sample() for _ in range(per_round)]
        samples["tp100"].append(timed(solvers[100]))
        samples["tp400"].append(timed(solvers[400]))
        samples["ref"].append(timed(lambda: reference_time(model, opt.segments, v0, v1)))
    med = {k: statistics.median(v) for k, v in samples.items()}
    time_paper, time_opt, t_ref_solver = med["paper"], med["opt"], med["ref"]
    tp100 = {"T": first[100][0], "excess": first[100][1], "time": med["tp100"]}
    tp400 = {"T": first[400][0], "excess": first[400][1], "time": med["tp400"]}
    mp, mo = paper.metrics(), opt.metrics()
    return {
        "name": name,
        "T_ref": T_ref,
        "T_ref_paper": T_ref_paper,
        "r_paper": paper.duration / T_ref_paper,
        "r_opt": opt.duration / T_ref,
        "rbar_paper": mp.rbar_p,
        "rbar_opt": mo.rbar_p,
        "ok_paper": feasible(paper),
        "ok_opt": feasible(opt),
        "ms_paper": 1e3 * time_paper,
        "ms_opt": 1e3 * time_opt,
        "ms_ref": 1e3 * t_ref_solver,
        "ms_tp100": 1e3 * tp100["time"],
        "ms_tp400": 1e3 * tp400["time"],
        "r_tp400": tp400["T"] / T_ref,
        "tp_excess100": tp100["excess"],
        "tp_excess400": tp400["excess"],
    }


def scenario_rows(robot, model, args) -> list[dict]:
    rows = []
    for case in ("I", "II", "III"):
        doc = load_case(case)
        trajs = {}
        samplers = {}
        for mode in ("paper", "optimal"):
            opts = PlanOptions(mode=mode, m=doc["options"]["m"])
            trajs[mode] = run_scenario(robot, doc, opts)
            samplers[mode] = lambda opts=opts, doc=doc: run_scenario(robot, doc, opts).planning_time
        rows.append(
            row_for(
                f"Case {case}", trajs["paper"], trajs["optimal"], samplers["paper"],
                samplers["optimal"], args, model,
            )
        )
    return rows


def chain_rows(planner: Planner, model, args) -> list[dict]:
    rows = []
    opt = PlanOptions(mode="optimal")
    for seed in range(args.chains):
        pts, turns = seeded_chain(seed)
        paper = planner.plan(StartState(), pts[1:])
        optimal = planner.plan(StartState(), pts[1:], opt)
        tp = lambda pts=pts: cold_plan(planner, pts[1:], PlanOptions())  # noqa: E731
        to = lambda pts=pts: cold_plan(planner, pts[1:], opt)  # noqa: E731
        label = f"chain {seed} ({', '.join(f'{t:+.0f}' for t in turns)})"
        rows.append(row_for(label, paper, optimal, tp, to, args, model))
    return rows


def cold_plan(planner: Planner, points: np.ndarray, options: PlanOptions) -> float:
    """Time of one plan with every corner new to the Planner (its curve caches cleared
    first), as toppra, which keeps nothing from one solve to the next."""
    planner.curve_cache.clear()
    planner.retime_cache.clear_curves()
    return timed(lambda: planner.plan(StartState(), points, options))


def case_one_replan(planner: Planner, runs: int) -> dict[str, float]:
    """As bench/planner_bench.py: one Algorithm 1 replan for Case I, warm, in-process; also
    with the corner not cached (the fold's curve-speed cache and the retiming's curve cache
    cleared before every call; the line staircases are the robot's, made with the Planner)."""
    case = load_case("I")
    first = case["waypoints"][0]["points"]
    t_new = case["waypoints"][1]["t"]
    route = first + case["waypoints"][1]["points"]
    out = {}
    for mode in ("paper", "optimal"):
        opts = PlanOptions(m=case["options"]["m"], mode=mode)
        cur = planner.plan(StartState(), first, opts)
        for cold in (False, True):
            for _ in range(50):
                planner.replan(cur, t_new, route, opts)
            times = []
            for _ in range(runs):
                if cold:
                    planner.curve_cache.clear()
                    planner.retime_cache.clear_curves()
                t0 = time.perf_counter()
                planner.replan(cur, t_new, route, opts)
                times.append(time.perf_counter() - t0)
            tag = mode + ("_cold" if cold else "")
            out[tag] = 1e3 * float(np.percentile(times, 50))
            out[tag + "_p99"] = 1e3 * float(np.percentile(times, 99))
    return out


def best_triangle_tvp(m: float, c: float, tau: float, length: float) -> float:
    """Rest-to-rest TVP without a speed limit, its constant acceleration taken at the peak
    speed it reaches (eq. 23 with sd_max = the peak), braking at tau/m: T = v_p/a + v_p/d."""
    lo, hi = 0.0, tau / c * (1 - 1e-12)
    for _ in range(200):
        vp = 0.5 * (lo + hi)
        a, d = (tau - c * vp) / m, tau / m
        if vp * vp / (2 * a) + vp * vp / (2 * d) > length:
            hi = vp
        else:
            lo = vp
    return vp / a + vp / d


def fig18(robot) -> dict:
    """Paper Fig. 18: a straight line of 0.7 m, TVP against the optimum."""
    out = {}
    planner = Planner(robot)
    tvp = planner.plan(StartState(), [[0.7, 0.0]])
    opt = planner.plan(StartState(), [[0.7, 0.0]], PlanOptions(mode="optimal"))
    t_ref = reference_time(planner.model, opt.segments, 0.0, 0.0, 4000)
    out["default"] = {
        "T_tvp": tvp.duration,
        "T_opt": opt.duration,
        "T_ref": t_ref,
        "rbar_tau_tvp": tvp.metrics().rbar_tau,
        "rbar_tau_opt": opt.metrics().rbar_tau,
    }
    fast = Planner(dataclasses.replace(robot, wheel_speed_max=(1e3, 1e3)))
    opt_f = fast.plan(StartState(), [[0.7, 0.0]], PlanOptions(mode="optimal"))
    tvp_f = fast.plan(StartState(), [[0.7, 0.0]])
    lim = fast.line_limits
    out["torque_only"] = {
        "T_tvp_planner": tvp_f.duration,
        "T_tvp_triangle": best_triangle_tvp(lim.m[0], lim.c[0], lim.tau_max[0], 0.7),
        "T_opt": opt_f.duration,
        "T_ref": reference_time(fast.model, opt_f.segments, 0.0, 0.0, 4000),
        "rbar_tau_tvp": tvp_f.metrics().rbar_tau,
        "rbar_tau_opt": opt_f.metrics().rbar_tau,
    }
    out["traj"] = (tvp, opt)
    return out


# ---------------------------------------------------------------------- output
def markdown(rows: list[dict], replan: dict, f18: dict, args) -> str:
    lines = [
        "# Optimal timing mode: benchmark",
        "",
        f"Machine: {args.machine}. Python {sys.version.split()[0]}. Default robot "
        "(planner/robots/burger.toml). Generated by `bench/optimal_bench.py`.",
        "",
        "## Case I replan (Algorithm 1 + retiming, warm, in-process)",
        "",
        "| mode | p50 [ms] | p99 [ms] | corner not cached: p50 [ms] | p99 [ms] | goal |",
        "|---|---:|---:|---:|---:|---|",
        f"| paper | {replan['paper']:.3f} | {replan['paper_p99']:.3f} | "
        f"{replan['paper_cold']:.3f} | {replan['paper_cold_p99']:.3f} | "
        f"paper: {PAPER_CASE_I_MS:.1f} ms (MATLAB, i7-6700) |",
        f"| optimal | {replan['optimal']:.3f} | {replan['optimal_p99']:.3f} | "
        f"{replan['optimal_cold']:.3f} | {replan['optimal_cold_p99']:.3f} | <= 1.5 ms |",
        "",
        "## Time and saturation on the same path",
        "",
        "T_ref: exact reference solver (planner/reference.py, 800 nodes per line, 2000 per curve)"
        " on the optimal plan's path. For the Cases the paper plan's executed path can differ "
        "slightly (the replans happen at other places), so T_paper is divided by T_ref of its "
        "own path. ok: passes the limit check of tests/test_timing.py. Times: p50 of the "
        f"planning calls ({args.runs} runs, every corner new to the planner as to toppra: "
        "Cases: all plan/replan calls of the scenario, a new Planner each run; chains: one "
        "plan, the curve caches cleared before it), of the reference solver and of toppra "
        f"({args.ref_runs} runs), taken in turns row by row. toppra exc.: max "
        "|tau|/tau_max - 1 of toppra's profile under the real model (viscous friction).",
        "",
        "| path | T_ref [s] | T_paper/T_ref | T_opt/T_ref | Rbar_p paper | Rbar_p opt | ok "
        "paper/opt | paper [ms] | optimal [ms] | reference [ms] | toppra 100 [ms] | toppra "
        "400 [ms] | toppra 400 / optimal | T_toppra400/T_ref | toppra exc. 100 / 400 |",
        "|---|---:|---:|---:|---:|---:|:---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        ok = ("y" if r["ok_paper"] else "N") + "/" + ("y" if r["ok_opt"] else "N")
        lines.append(
            f"| {r['name']} | {r['T_ref']:.4f} | {r['r_paper']:.4f} | {r['r_opt']:.4f} | "
            f"{100 * r['rbar_paper']:.1f} % | {100 * r['rbar_opt']:.1f} % | {ok} | "
            f"{r['ms_paper']:.2f} | {r['ms_opt']:.2f} | {r['ms_ref']:.0f} | "
            f"{r['ms_tp100']:.0f} | {r['ms_tp400']:.0f} | {r['ms_tp400'] / r['ms_opt']:.1f}x | "
            f"{r['r_tp400']:.4f} | "
            f"{100 * r['tp_excess100']:+.0f} % / {100 * r['tp_excess400']:+.0f} % |"
        )
    ro = [r["r_opt"] for r in rows]
    rp = [r["r_paper"] for r in rows]
    speedup = [r["ms_tp400"] / r["ms_opt"] for r in rows]
    lines += [
        "",
        f"Summary over {len(rows)} paths: T_opt/T_ref max {max(ro):.4f}, median "
        f"{statistics.median(ro):.4f}; T_paper/T_ref median {statistics.median(rp):.4f}, max "
        f"{max(rp):.4f}; Rbar_p optimal min {100 * min(r['rbar_opt'] for r in rows):.1f} %; "
        f"feasible: paper {sum(r['ok_paper'] for r in rows)}/{len(rows)}, optimal "
        f"{sum(r['ok_opt'] for r in rows)}/{len(rows)}; p50 of the per-path medians: paper "
        f"{statistics.median(r['ms_paper'] for r in rows):.2f} ms, optimal "
        f"{statistics.median(r['ms_opt'] for r in rows):.2f} ms, reference "
        f"{statistics.median(r['ms_ref'] for r in rows):.0f} ms, toppra 100 / 400 "
        f"{statistics.median(r['ms_tp100'] for r in rows):.0f} / "
        f"{statistics.median(r['ms_tp400'] for r in rows):.0f} ms; toppra torque excess "
        f"{100 * min(r['tp_excess400'] for r in rows):.0f} % to "
        f"{100 * max(r['tp_excess400'] for r in rows):.0f} % (400 points); toppra 400 / "
        f"optimal {min(speedup):.1f}x to {max(speedup):.1f}x ({sum(x >= 10.0 for x in speedup)}"
        f" of {len(rows)} paths >= 10x).",
        "",
        "## Fig. 18: TVP against the optimum on a 0.7 m straight line",
        "",
        "| setting | T_TVP [s] | T_opt [s] | T_ref [s] | T_TVP/T_opt - 1 | Rbar_tau TVP | "
        "Rbar_tau opt |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    d = f18["default"]
    lines.append(
        f"| default robot (speed and torque limits) | {d['T_tvp']:.4f} | {d['T_opt']:.4f} | "
        f"{d['T_ref']:.4f} | {100 * (d['T_tvp'] / d['T_opt'] - 1):.1f} % | "
        f"{100 * d['rbar_tau_tvp']:.1f} % | {100 * d['rbar_tau_opt']:.1f} % |"
    )
    q = f18["torque_only"]
    lines.append(
        f"| qd_max huge, TVP with a at its peak speed | {q['T_tvp_triangle']:.4f} | "
        f"{q['T_opt']:.4f} | {q['T_ref']:.4f} | {100 * (q['T_tvp_triangle'] / q['T_opt'] - 1):.1f}"
        f" % | - | {100 * q['rbar_tau_opt']:.1f} % |"
    )
    lines.append(
        f"| qd_max huge, paper-mode planner (eq. 23 at its lowered top speed) | "
        f"{q['T_tvp_planner']:.4f} | {q['T_opt']:.4f} | {q['T_ref']:.4f} | "
        f"{100 * (q['T_tvp_planner'] / q['T_opt'] - 1):.1f} % | {100 * q['rbar_tau_tvp']:.1f} % |"
        f" {100 * q['rbar_tau_opt']:.1f} % |"
    )
    lines.append(
        f"| paper (Fig. 18) | | | | {100 * PAPER_FIG18['t_ratio']:.1f} % | "
        f"{100 * PAPER_FIG18['rbar_tau_tvp']:.1f} % | {100 * PAPER_FIG18['rbar_tau_opt']:.0f} % |"
    )
    return "\n".join(lines) + "\n"


def plot(rows: list[dict], f18: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(13, 4.5))
    ax = axes[0]
    x = np.arange(len(rows))
    ax.bar(x - 0.2, [r["r_paper"] for r in rows], 0.4, label="paper (TVP + constant sd)")
    ax.bar(x + 0.2, [r["r_opt"] for r in rows], 0.4, label="optimal")
    ax.axhline(1.01, color="k", ls="--", lw=0.8, label="1 % goal")
    ax.set_xticks(x, [r["name"].split(" (")[0] for r in rows], rotation=70, fontsize=7)
    ax.set_ylabel("T / T_ref")
    ax.set_ylim(0.98, max(r["r_paper"] for r in rows) * 1.02)
    ax.legend(fontsize=8)
    ax.set_title("Time against the exact reference on the same path")
    ax = axes[1]
    tvp, opt = f18["traj"]
    for traj, name in ((tvp, "TVP (paper)"), (opt, "optimal")):
        smp = traj.sample_uniform(500.0)
        ax.plot(smp.t, smp.v, label=f"{name}: v")
        ax.plot(smp.t, smp.R_tau * 0.22, ls=":", label=f"{name}: R_tau x 0.22")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("v [m/s]")
    ax.legend(fontsize=8)
    ax.set_title("Fig. 18: 0.7 m line, default robot")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--chains", type=int, default=20)
    parser.add_argument("--runs", type=int, default=30, help="timing runs of the planner")
    parser.add_argument("--ref-runs", type=int, default=5, help="timing runs of ref./toppra")
    parser.add_argument("--replan-runs", type=int, default=1000)
    parser.add_argument("--out", default="out")
    parser.add_argument(
        "--machine", default="this machine (2 cores, shared with other work: timings are noisy)"
    )
    args = parser.parse_args(argv)
    robot = load_robot()
    planner = Planner(robot)
    model = planner.model
    replan = case_one_replan(planner, args.replan_runs)
    rows = scenario_rows(robot, model, args) + chain_rows(planner, model, args)
    f18 = fig18(robot)
    text = markdown(rows, replan, f18, args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "optimal_bench.md").write_text(text, encoding="utf-8")
    plot(rows, f18, out / "optimal_bench.png")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
