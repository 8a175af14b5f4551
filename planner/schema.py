"""The trajectory document: one schema for JSON and msgpack (``twr.trajectory``, version 1).

    {"schema": "twr.trajectory", "version": 1, "mode": "paper",
     "robot": {...RobotParams...}, "waypoints": [[x, y], ...], "duration": T,
     "planning_time_s": 0.0004,
     "segments": [{"index": 0, "t_start": 0.0, "t_end": 1.2, "target": 0, "corner_r": null,
                   "geometry": {"type": "line", "p0": [x, y], "p1": [x, y]}
                             | {"type": "bezier5", "control_points": [[x, y] x 6]}
                             | {"type": "rotation", "position": [x, y], "yaw0": a, "angle": b},
                   "timing": {"type": "phases", "t": [...], "s": [...], "sd": [...],
                              "sdd": [...]}}, ...],
     "metrics": {"duration", "rbar_p", "rbar_v", "rbar_tau", "R_v_max", "R_tau_max"},
     "samples": {"rate": 100.0, "t": [...], "x", "y", "yaw", "v", "omega", "s", "sd", "sdd",
                 "qd": [[right, left], ...], "qdd", "tau", "segment", "R_v", "R_tau", "R_p"},
     "info": {...diagnostics: corners, r used, back-offs, the timing law used...}}

Times are seconds from the trajectory's start; the segments and their timing laws define
the trajectory (the samples are a convenience and are recomputed on import).

Packed samples (``packed=True``, the msgpack form): every array of ``samples`` is a byte
string of little-endian float64 (:data:`PACKED_DTYPE`; pairs interleaved right, left, ...;
``segment`` as float64 too) and ``"count"``, the number of samples, stands beside ``"rate"``:
packing and unpacking is a copy, where a list costs a Python float object per number.

This module knows the document, not the :class:`planner.trajectory.Trajectory` class:
:func:`fields_of` returns the constructor arguments that ``Trajectory.from_dict`` uses.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import msgpack
import numpy as np

from .errors import ScheduleError
from .path import segment_from_dict
from .profile import PhaseProfile
from .robot import RobotParams
from .saturation import MAX_SAMPLES, METRICS_RATE
from .timed_segment import TimedSegment

if TYPE_CHECKING:
    from .trajectory import Trajectory

SCHEMA = "twr.trajectory"
VERSION = 1
PACKED_DTYPE = "<f8"  # packed arrays: little-endian IEEE-754 float64
# [s] the longest plan the planner service accepts and 'twr plan' exports (their default
# --max-duration): a document's samples and metrics, and the monitor's record of a plan,
# cost memory and time in proportion to its duration.
MAX_DURATION = 300.0


def to_dict(
    traj: Trajectory, sample_rate: float | None = 100.0, metrics_rate: float = METRICS_RATE,
    packed: bool = False,
) -> dict[str, Any]:
    """The document of ``traj``; ``sample_rate=None`` leaves the samples out.

    ``metrics`` are eq. 25 on a uniform grid at ``metrics_rate`` Hz
    (:meth:`Trajectory.metrics`); ``packed``: the samples as packed arrays (module doc)."""
    doc: dict[str, Any] = {
        "schema": SCHEMA,
        "version": VERSION,
        "mode": traj.mode,
        "robot": traj.robot.to_dict(),
        "waypoints": traj.waypoints.tolist(),
        "duration": traj.duration,
        "planning_time_s": traj.planning_time,
        "segments": [
            {
                "index": i,
                "t_start": seg.t_start,
                "t_end": seg.t_end,
                "target": seg.target,
                "corner_r": seg.corner_r,
                "geometry": seg.geometry.to_dict(),
                "timing": seg.profile.to_dict(),
            }
            for i, seg in enumerate(traj.segments)
        ],
        "metrics": traj.metrics(metrics_rate).to_dict(),
        "info": _plain(traj.info),
    }
    if sample_rate:
        rate = min(float(sample_rate), MAX_SAMPLES / max(traj.duration, 1e-9))
        smp = traj.sample_uniform(rate)
        if packed:
            doc["samples"] = {"rate": rate, "count": len(smp), **{
                name: np.ascontiguousarray(getattr(smp, name), dtype=PACKED_DTYPE).tobytes()
                for name in smp.__dataclass_fields__}}
        else:
            doc["samples"] = {"rate": rate, **smp.to_dict()}
    return doc


def fields_of(doc: Any) -> dict[str, Any]:
    """The :class:`Trajectory` constructor arguments of a document (raises
    :class:`ScheduleError` naming what is wrong)."""
    if not isinstance(doc, dict):
        raise ScheduleError("a trajectory document must be a JSON object / msgpack map")
    if doc.get("schema") != SCHEMA:
        raise ScheduleError(f"schema must be {SCHEMA!r}, got {doc.get('schema')!r}", field="schema")
    if doc.get("version") != VERSION:
        raise ScheduleError(
            f"unsupported version {doc.get('version')!r} (this reader knows {VERSION})",
            field="version",
        )
    try:
        robot = RobotParams.from_dict(doc["robot"])
        segments = []
        for i, item in enumerate(doc["segments"]):
            try:
                geometry = segment_from_dict(item["geometry"])
                timing = item["timing"]
                if timing.get("type") != "phases":
                    raise ScheduleError(f"segments[{i}].timing.type must be 'phases'")
                profile = PhaseProfile.from_dict(timing)
                if not (
                    len(profile.t)
                    == len(profile.s) + 1
                    == len(profile.sd) + 1
                    == len(profile.sdd) + 1
                ):
                    raise ScheduleError(f"segments[{i}].timing arrays have inconsistent lengths")
                if not all(np.all(np.isfinite(a)) for a in (profile.t, profile.s, profile.sd)):
                    raise ScheduleError(f"segments[{i}].timing has non-finite values")
                t_start = float(item["t_start"])
                if not math.isfinite(t_start):
                    raise ScheduleError(f"segments[{i}].t_start must be finite")
            except ScheduleError:
                raise
            except (KeyError, TypeError, ValueError) as exc:
                raise ScheduleError(f"segments[{i}] is malformed: {exc}", field="segments") from exc
            corner_r = item.get("corner_r")
            segments.append(
                TimedSegment(
                    geometry,
                    profile,
                    t_start,
                    int(item.get("target", -1)),
                    None if corner_r is None else float(corner_r),
                )
            )
        if not segments:
            raise ScheduleError("a trajectory needs at least one segment", field="segments")
        return {
            "robot": robot,
            "segments": tuple(segments),
            "waypoints": np.asarray(doc.get("waypoints", []), dtype=float).reshape(-1, 2),
            "mode": str(doc.get("mode", "paper")),
            "planning_time": float(doc.get("planning_time_s", 0.0)),
            "info": dict(doc.get("info", {})),
        }
    except ScheduleError:
        raise
    except (KeyError, TypeError, ValueError) as exc:
        raise ScheduleError(f"malformed trajectory document: {exc}") from exc


def dump_json(doc: dict[str, Any]) -> str:
    return json.dumps(doc, allow_nan=False)


def load_json(text: str | bytes) -> Any:
    try:
        return json.loads(text)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ScheduleError(f"invalid JSON: {exc}") from exc


def dump_msgpack(doc: dict[str, Any]) -> bytes:
    return msgpack.packb(doc, use_bin_type=True)


def load_msgpack(data: bytes) -> Any:
    try:
        return msgpack.unpackb(data, raw=False)
    except Exception as exc:  # msgpack raises several unrelated exception types
        raise ScheduleError(f"invalid msgpack: {exc}") from exc


def _plain(value: Any) -> Any:
    """Diagnostics as JSON-safe plain data (inf becomes null)."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple | Sequence) and not isinstance(value, str | bytes):
        return [_plain(v) for v in value]  # (a Sequence: a replan's shared corners)
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
