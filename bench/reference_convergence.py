"""Convergence, accuracy and run time of the reference solver (planner/reference.py).

    python bench/reference_convergence.py [--max-nodes 16000]

Prints: T(N) on a straight line against the closed form, T(N) on curved paths (relative change
per grid doubling), agreement with toppra at fv = 0 and the run time at 1000 / 4000 points.
``--max-nodes`` caps every grid (a quick run).
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from twr.planner.model import DiffDriveModel
from twr.planner.reference import coefficients_from_twist, solve_time_optimal_path
from twr.planner.reference_paths import bump_curve, line, line_closed_form
from twr.planner.robot import load_robot
from twr.planner.toppra_adapter import duration, toppra_profile

TOPPRA_POINTS = 400


def timed(coeffs, s, tau, qd, sd0, sd1, repeat=3):
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        sol = solve_time_optimal_path(coeffs, s, tau, qd, sd0, sd1)
        best = min(best, time.perf_counter() - t0)
    return sol, best


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--max-nodes", type=int, default=16000,
                        help="largest grid of any row (default 16000)")
    args = parser.parse_args(argv)

    def grids(*sizes: int) -> list[int]:
        return [n for n in sizes if n <= args.max_nodes] or [min(sizes)]

    model = DiffDriveModel(load_robot())
    tau, qd = model.tau_max, model.qd_max
    huge = np.array([1e6, 1e6])
    print("== straight line 0.7 m, torque limit only: T vs closed form")
    z1, z2 = line(0.7)
    co = coefficients_from_twist(model, z1, z2)
    m, _, c, _ = co(np.zeros(1))
    for sd0, sd1 in ((0.0, 0.0), (0.1, 0.05), (0.0, 0.2)):
        Tc = line_closed_form(float(m[0, 0]), float(c[0, 0]), float(tau[0]), sd0, sd1)
        errs = []
        for n in grids(250, 500, 1000, 2000, 4000):
            sol = solve_time_optimal_path(co, np.linspace(0, 1, n), tau, huge, sd0, sd1)
            errs.append(f"{n}:{sol.duration / Tc - 1:+.2e}")
        print(f"  sd0={sd0} sd1={sd1} T_closed={Tc:.9f}  rel.err " + "  ".join(errs))

    print("== curved paths kappa(s) = k0 sin^2(pi s / S), default robot, rest to rest")
    for k0, S in ((6.0, 1.2), (20.0, 0.6), (30.0, 0.5)):
        z1, z2, _ = bump_curve(k0, S)
        co = coefficients_from_twist(model, z1, z2)
        prev = None
        row = []
        for n in grids(250, 500, 1000, 2000, 4000, 8000, 16000):
            sol = solve_time_optimal_path(co, np.linspace(0, S, n), tau, qd, 0.0, 0.0)
            if prev is not None:
                row.append(f"{n}:{sol.duration / prev - 1:+.1e}")
            prev = sol.duration
        print(f"  k0={k0} S={S} T={prev:.8f}  rel. change per doubling " + " ".join(row))

    print(f"== toppra (TOPP-RA, Interpolation scheme, {TOPPRA_POINTS} grid points) at fv = 0")
    try:
        import toppra
    except ImportError:
        print("  toppra not installed (pip install -e '.[bench]')")
    else:
        if hasattr(toppra, "setup_logging"):
            toppra.setup_logging("WARNING")
        mdl = DiffDriveModel(dataclasses.replace(load_robot(), viscous_friction=(0.0, 0.0)))
        fine = min(8000, args.max_nodes)
        for k0, S in ((6.0, 1.0), (20.0, 0.6)):
            z1, z2, _ = bump_curve(k0, S)
            t0 = time.perf_counter()
            out = toppra_profile(mdl, z1, z2, S, TOPPRA_POINTS, friction=False)
            dt_toppra = time.perf_counter() - t0
            if out is None:
                print(f"  k0={k0} S={S}: toppra found no parameterization")
                continue
            grid, sd_t, _ = out
            T_t = duration(grid, sd_t)
            co = coefficients_from_twist(mdl, z1, z2)
            ref_grid = solve_time_optimal_path(co, grid, mdl.tau_max, mdl.qd_max, 0, 0).duration
            ref = solve_time_optimal_path(
                co, np.linspace(0, S, fine), mdl.tau_max, mdl.qd_max, 0, 0
            )
            print(
                f"  k0={k0} S={S}: toppra T={T_t:.6f} ({dt_toppra * 1e3:.0f} ms), "
                f"reference T({TOPPRA_POINTS})={ref_grid:.6f}, T({fine})={ref.duration:.6f}, "
                f"toppra/ref-1={T_t / ref.duration - 1:+.2e}"
            )

    print("== run time (best of 3), curve k0=6 S=1.2, default robot")
    z1, z2, _ = bump_curve(6.0, 1.2)
    co = coefficients_from_twist(model, z1, z2)
    for n in grids(1000, 4000):
        sol, dt = timed(co, np.linspace(0, 1.2, n), tau, qd, 0.0, 0.0)
        tt = np.linspace(0, sol.duration, 5001)
        s, sd, sdd = sol.sample(tt)
        mm, b, c, w = co(s)
        tq = mm * sdd[:, None] + b * (sd**2)[:, None] + c * sd[:, None]
        mn, bn, cn, wn = co(sol.s)
        tqn = mn * sol.sdd[:, None] + bn * (sol.sd**2)[:, None] + cn * sol.sd[:, None]
        print(
            f"  N={n}: {dt * 1e3:.1f} ms; max |tau|/tau_max nodes {np.max(np.abs(tqn) / tau):.9f},"
            f" samples {np.max(np.abs(tq) / tau):.6f}; max |qd|/qd_max samples "
            f"{np.max(np.abs(w * sd[:, None]) / qd):.8f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
