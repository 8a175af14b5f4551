"""Scenarios: way-points that become known at given times (the paper's Cases I-III).

A scenario is plain data (the CLI reads it from JSON)::

    {"name": "Case I", "start": {"position": [0, 0], "heading": 0.0, "speed": 0.0},
     "waypoints": [{"t": 0.0, "points": [[0.5, 0.0]]}, {"t": 0.3, "points": [[0.8, 0.4]]}],
     "options": {"r": 0.1, "m": 3}}

``options`` are goal fields, named and checked as on the wire (:mod:`planner.goal_fields`:
``heading``, ``v_final``, ``mode``, ``r``, ``m``, ``wheel_jerk_max``), so that a scenario's
options can be sent as a goal's.

:func:`run_scenario` plans at t = 0 with what is known, replans at each arrival time from
the plan's state at that time (appending the new way-points to the route), and returns the
trajectory as executed from its start to the end, replans included.
"""

from __future__ import annotations

import json
import math
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .api import Planner
from .errors import PlannerError
from .goal_fields import goal_options
from .options import PlanOptions, StartState
from .robot import RobotParams
from .timed_segment import chain_segments
from .trajectory import Trajectory

CASES = ("I", "II", "III")
"""The paper's cases, shipped as ``scenarios/case_<N>.json`` beside this module."""


def case_path(case: str) -> Path:
    """The shipped scenario file of a paper case (``"I"``, ``"II"``, ``"III"``)."""
    return Path(str(resources.files(__package__) / "scenarios" / f"case_{case}.json"))


def load_case(case: str) -> dict[str, Any]:
    """The scenario document of a paper case."""
    if case not in CASES:
        raise PlannerError(f"unknown case {case!r}; expected one of {', '.join(CASES)}",
                           field="case")
    return json.loads(case_path(case).read_text(encoding="utf-8"))


def parse_scenario(doc: Any) -> tuple[StartState, list[tuple[float, np.ndarray]], PlanOptions]:
    """The start, the way-points by arrival time (sorted) and the options of a scenario."""
    if not isinstance(doc, dict):
        raise PlannerError("a scenario must be an object", field="scenario")
    start_doc = doc.get("start", {})
    start = StartState(
        tuple(start_doc.get("position", (0.0, 0.0))),
        start_doc.get("heading", 0.0),
        float(start_doc.get("speed", 0.0)),
    )
    events = []
    for i, item in enumerate(doc.get("waypoints", [])):
        t = float(item.get("t", 0.0))
        if not math.isfinite(t) or t < 0.0:
            raise PlannerError(f"waypoints[{i}].t must be a finite time >= 0", field="waypoints")
        events.append((t, np.asarray(item["points"], dtype=float).reshape(-1, 2)))
    if not events:
        raise PlannerError("a scenario needs at least one way-point", field="waypoints")
    events.sort(key=lambda e: e[0])
    options = goal_options(doc.get("options", {}), PlanOptions(), where="options")
    return start, events, options


def run_scenario(
    robot: RobotParams, doc: dict[str, Any], options: PlanOptions | None = None
) -> Trajectory:
    """The executed trajectory of a scenario; ``options`` override the scenario's own."""
    start, events, own = parse_scenario(doc)
    base = own if options is None else options
    planner = Planner(robot)
    t_first, pts = events[0]
    current = planner.plan(start, pts, base)
    offset = t_first  # scenario time of current's time 0
    executed: list = []
    replans = [{"t": t_first, "planning_time_s": current.planning_time}]
    for t_k, new_pts in events[1:]:
        local = min(t_k - offset, current.duration)
        nxt = planner.replan(current, local, new_pts, base, append=True)
        executed.extend(current.truncated_at(local))
        replans.append({"t": offset + local, "planning_time_s": nxt.planning_time})
        current = nxt
        offset += local
    executed.extend(current.segments)
    segments = chain_segments([s for s in executed if s.duration > 0.0])
    all_points = np.vstack([p for _, p in events])
    info = {
        "scenario": doc.get("name", ""),
        "replans": replans,
        "corners": current.info.get("corners", []),
        "start_time": t_first,
    }
    return Trajectory(
        robot,
        segments,
        all_points,
        base.mode,
        sum(r["planning_time_s"] for r in replans),
        info,
    )
