"""The navigator's route search, two libraries on the same cost grid
(services/navigator/routing.py): scikit-image's ``MCP_Geometric`` (Dijkstra in Cython on
the array) and networkx's A* (an explicit graph of the free cells, Euclidean heuristic),
on a square grid of random boxes at 5 cm, corner to corner.  Printed: the time of each
(networkx's with the building of its graph, which a map that changes at every scan needs
anew), and the route cost of both (the same, to rounding: both are exact on the
8-connected graph).

    python bench/routing_bench.py [--size 200] [--runs 5]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from twr.services.navigator.routing import (
    RouteCosts,
    cost_grid,
    route_cells,
    route_cells_networkx,
)


def grid_of(size: int, seed: int):
    rng = np.random.default_rng(seed)
    occ = np.zeros((size, size), bool)
    for _ in range(size // 8):
        j, i = rng.integers(0, size - 10, 2)
        occ[j:j + rng.integers(2, 10), i:i + rng.integers(2, 10)] = True
    occ[:12, :12] = occ[-12:, -12:] = False
    unknown = rng.random((size, size)) < 0.3
    return cost_grid(occ, unknown, 0.05, (0.0, 0.0), RouteCosts(inflation=0.2))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=200, help="cells a side")
    ap.add_argument("--runs", type=int, default=5)
    a = ap.parse_args(argv)
    n = a.size
    start, goal = (5, 5), (n - 6, n - 6)
    mcp, nx_total, nx_cost, mcp_cost = [], [], [], []
    for run in range(a.runs):
        grid = grid_of(n, run)
        t0 = time.perf_counter()
        a_res = route_cells(grid, start, goal)
        t1 = time.perf_counter()
        b_res = route_cells_networkx(grid, start, goal)
        t2 = time.perf_counter()
        mcp.append((t1 - t0) * 1e3)
        nx_total.append((t2 - t1) * 1e3)
        mcp_cost.append(a_res[1] if a_res else float("nan"))
        nx_cost.append(b_res[1] if b_res else float("nan"))
    diff = max(abs(x - y) for x, y in zip(mcp_cost, nx_cost, strict=True))
    print(f"{'library (' + str(n) + ' x ' + str(n) + ' cells)':32s} {'p50 [ms]':>9s} "
          f"{'max [ms]':>9s} {'cost p50 [m]':>12s}")
    print(f"{'skimage MCP_Geometric':32s} {np.median(mcp):9.1f} {max(mcp):9.1f} "
          f"{np.median(mcp_cost):12.3f}")
    print(f"{'networkx A* (graph + search)':32s} {np.median(nx_total):9.1f} "
          f"{max(nx_total):9.1f} {np.median(nx_cost):12.3f}")
    print(f"networkx / skimage: {np.median(nx_total) / np.median(mcp):.1f}x; "
          f"largest cost difference {diff:.2e} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
