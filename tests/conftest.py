"""Session set-up shared by the test modules."""

from __future__ import annotations


def pytest_sessionstart(session) -> None:  # noqa: ARG001 - pytest's hook signature
    # Compile the planner's kernels (planner/optimal_kernels.py) into numba's cache before
    # any test starts a service process: on a fresh checkout every such process would
    # otherwise compile them itself (seconds each) while a test waits for it to be ready.
    from twr.planner import Planner, load_robot

    Planner(load_robot())
