"""``twr``: the command-line interface.

Subcommands::

    twr plan     plan offline (way-points, a paper case or a scenario file); write the
                 trajectory document (JSON / msgpack) and a figure
    twr send     send a goal to the planner service (Zenoh get on {prefix}/{robot}/plan)
    twr stop     stop a robot along its path (put on {prefix}/{robot}/stop)
    twr map      give a robot's planner a map (put on {prefix}/{robot}/map), or clear it
    twr metrics  query the monitor ({prefix}/{robot}/metrics[/plans[/<id>]])
    twr status   services and robots alive (liveliness) and each robot's summary
    twr up       start the router and the services (twr.services.tools.launcher)
    twr demo     the main job: start everything, drive Cases I-III, metrics table, plots

The goal's options are the same flags in ``plan`` and ``send`` (``--mode``, ``--r``, ``--m``,
``--final-heading``, ``--final-speed``, ``--jerk``: the table of twr.planner.goal_fields,
parsed by the core as the wire's goals are); the Zenoh commands spell the session mode
``--zenoh-mode``.

Exit codes: 0 ok; 2 usage or bad input; 3 the planner rejected the input (``error: <code>:
<message>`` on stderr); 4 no connection, no reply or a timeout (Zenoh commands).
Zenoh, matplotlib and the launcher are imported only by the subcommands that need them.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

EXIT_OK = 0
EXIT_USAGE = 2
EXIT_REJECTED = 3
EXIT_UNREACHABLE = 4

DEFAULT_TIMEOUT = 5.0  # [s] Zenoh get timeout
MAX_RATE = 10_000.0  # [Hz] largest --rate of 'twr plan'
NOT_RUNNING_HINT = (
    "hint: are the services running? start them with 'twr up' (and check --connect)"
)


class CliError(Exception):
    """A failure the CLI reports with ``error: <code>: <message>`` and an exit code."""

    def __init__(
        self, message: str, *, code: str = "usage", exit_code: int = EXIT_USAGE,
        field: str | None = None, hint: str | None = None,
    ) -> None:
        super().__init__(message)
        self.code = code
        self.exit_code = exit_code
        self.field = field
        self.hint = hint


# ---------------------------------------------------------------------- input helpers
def _json_or_file(text: str, option: str) -> Any:
    """Parse ``text`` as JSON, or else read it as the path of a JSON file."""
    stripped = text.strip()
    if stripped[:1] in ("[", "{"):
        try:
            return json.loads(stripped)
        except json.JSONDecodeError as exc:
            raise CliError(f"{option}: invalid JSON: {exc}", code="invalid_json",
                           field=option.lstrip("-")) from exc
    path = Path(text)
    try:
        raw = path.read_text(encoding="utf-8")
    except (OSError, ValueError) as exc:  # ValueError: a NUL byte or undecodable text
        raise CliError(
            f"{option}: neither a JSON list nor a readable file: {text!r} "
            f"({getattr(exc, 'strerror', None) or exc})", code="unreadable_file",
            field=option.lstrip("-"),
        ) from exc
    try:
        return json.loads(raw)
    except json.JSONDecodeError as exc:
        raise CliError(f"{option}: {path} is not valid JSON: {exc}", code="invalid_json",
                       field=option.lstrip("-")) from exc


def _points(value: Any, option: str, *, min_points: int = 1) -> list[list[float]]:
    """A list of [x, y] pairs of numbers (finiteness is left to the planner)."""
    if isinstance(value, dict) and "points" in value:
        value = value["points"]
    field = option.lstrip("-")
    if not isinstance(value, list) or not value:
        raise CliError(f"{option} must be a non-empty JSON list of [x, y] points",
                       code="invalid_waypoints", field=field)
    out: list[list[float]] = []
    for i, p in enumerate(value):
        if (not isinstance(p, list | tuple) or len(p) != 2
                or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in p)):
            raise CliError(f"{option}[{i}] must be a pair of numbers [x, y], got {p!r}",
                           code="invalid_waypoints", field=f"{field}[{i}]")
        out.append([float(p[0]), float(p[1])])
    if len(out) < min_points:
        raise CliError(
            f"{option} needs at least {min_points} points (the first is the start), "
            f"got {len(out)}", code="invalid_waypoints", field=field,
        )
    return out


def _finite(value: float | None, option: str) -> float | None:
    if value is not None and not math.isfinite(value):
        raise CliError(f"{option} must be a finite number, got {value!r}",
                       code="invalid_argument", field=option.lstrip("-"))
    return value


def _load_scenario(path: Path, option: str) -> dict[str, Any]:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise CliError(f"{option}: cannot read scenario file {path} ({exc.strerror or exc})",
                       code="unreadable_file", field=option.lstrip("-")) from exc
    except json.JSONDecodeError as exc:
        raise CliError(f"{option}: {path} is not valid JSON: {exc}", code="invalid_json",
                       field=option.lstrip("-")) from exc
    except ValueError as exc:  # a NUL byte in the path, or text that is not UTF-8
        raise CliError(f"{option}: cannot read scenario file {path!r} ({exc})",
                       code="unreadable_file", field=option.lstrip("-")) from exc
    if not isinstance(doc, dict):
        raise CliError(f"{option}: a scenario must be a JSON object", code="invalid_scenario",
                       field=option.lstrip("-"))
    return doc


_ARG_TYPES = {"number": float, "integer": int, "name": str}


def _add_goal_flags(parser: argparse.ArgumentParser) -> None:
    """One flag per goal field (twr.planner.goal_fields), dest = its wire key."""
    from twr.planner.goal_fields import GOAL_FIELDS

    for f in GOAL_FIELDS:
        bounded = f.minimum is not None or f.maximum is not None
        parser.add_argument(f.flag, dest=f.key, type=_ARG_TYPES[f.kind], default=None,
                            metavar=f.metavar,
                            help=f"{f.help}; {f.range_text()}" if bounded else f.help)


def _goal_values(args: argparse.Namespace) -> dict[str, Any]:
    """The goal fields given on the command line, by wire key, checked by the core (errors
    name the flags)."""
    from twr.planner.goal_fields import GOAL_FIELDS, parse_goal_fields

    given = {f.key: getattr(args, f.key) for f in GOAL_FIELDS
             if getattr(args, f.key) is not None}
    return parse_goal_fields(given, spelling="flag")


# ---------------------------------------------------------------------- twr plan
def cmd_plan(args: argparse.Namespace) -> int:
    from twr import planner
    from twr.planner.goal_fields import goal_options
    from twr.planner.scenario import case_path, parse_scenario, run_scenario

    rate = _finite(args.rate, "--rate")
    if rate is None or not 0.0 <= rate <= MAX_RATE:
        raise CliError(f"--rate must be in [0, {MAX_RATE:g}] (0: no samples), got "
                       f"{args.rate!r}", code="invalid_argument", field="rate")
    if not args.max_duration > 0.0 or not math.isfinite(args.max_duration):
        raise CliError(f"--max-duration must be a finite number > 0, got {args.max_duration!r}",
                       code="invalid_argument", field="max-duration")
    for opt in ("start_heading", "start_speed", "max_deviation", "simplify"):
        _finite(getattr(args, opt), "--" + opt.replace("_", "-"))
    goal = _goal_values(args)
    robot = planner.load_robot(args.robot)
    if args.map is not None and args.waypoints is None:
        raise CliError("--map works with --waypoints only", code="invalid_argument",
                       field="map")
    occupancy = _load_map(args.map) if args.map is not None else None

    case: str | None = None
    paper_rbar_p: float | None = None
    if args.waypoints is not None:
        points = _simplified(_points(_json_or_file(args.waypoints, "--waypoints"),
                                     "--waypoints", min_points=2), args.simplify)
        start = planner.StartState(
            (points[0][0], points[0][1]), args.start_heading, args.start_speed or 0.0
        )
        options = goal_options(goal, planner.PlanOptions())
        core = planner.Planner(robot)
        if args.max_deviation is not None:
            from twr.planner.corners import plan_fastest_corners

            choice = plan_fastest_corners(
                core, start, points[1:], options, max_deviation=args.max_deviation,
                occupancy=occupancy,
            )
            traj = choice.trajectory
            print(f"corner search: {choice.time_saved:.3f} s saved against the default r "
                  f"within {args.max_deviation:g} m ({choice.plans_tried} plans)")
        else:
            traj = core.plan(start, points[1:], options, occupancy=occupancy)
        label = f"{len(points) - 1} way-point(s)"
        if not traj.duration <= args.max_duration:
            # Metrics and exports cost memory in proportion to the duration.
            raise CliError(
                f"--waypoints: the plan would last {float(traj.duration):.1f} s, more than "
                f"--max-duration {args.max_duration:g} s", code="plan_too_long",
                exit_code=EXIT_REJECTED, field="waypoints",
            )
    else:
        for flag in ("max_deviation", "simplify"):
            if getattr(args, flag) is not None:
                name = flag.replace("_", "-")
                raise CliError(f"--{name} works with --waypoints only",
                               code="invalid_argument", field=name)
        if args.case is not None:
            case = args.case
            path, option = case_path(case), "--case"
            if not path.is_file():
                raise CliError(f"--case {case}: scenario file {path} not found",
                               code="unknown_case", field="case")
        else:
            path, option = Path(args.scenario), "--scenario"
        doc = _override_start(_load_scenario(path, option), args)
        try:
            # The command line's goal fields over the scenario's own options.
            options = goal_options(goal, parse_scenario(doc)[2])
            traj = run_scenario(robot, doc, options)
        except planner.PlannerError:
            raise
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise CliError(f"{option}: malformed scenario {path}: {type(exc).__name__}: {exc}",
                           code="invalid_scenario", field="scenario") from exc
        label = str(doc.get("name") or path.stem)
        paper = doc.get("paper")
        if case is not None and isinstance(paper, dict):
            paper_rbar_p = paper.get("rbar_p")

    written = _write_trajectory(traj, args.out, rate) if args.out else None
    print(summary_text(traj, label, case=case, written=written, rate=rate,
                       paper_rbar_p=paper_rbar_p))
    if occupancy is not None:
        info = traj.info["map"]
        print(f"Map {args.map}: {occupancy.width} x {occupancy.height} cells of "
              f"{occupancy.resolution:g} m; clearance kept: {info['footprint_radius']:.3f} m "
              f"footprint + {info['inflation']:g} m inflation; {info['limited_segments']} "
              f"segment(s) with a speed cap near space that is not known free.")
    if args.plot:
        _write_plot(traj, args.plot, label, case, paper_rbar_p)
        print(f"Figure: {args.plot}")
    return EXIT_OK


def _load_map(path: str) -> Any:
    """``--map FILE.yaml``: a map_server map (bad files exit 2, naming the field)."""
    from twr.planner.errors import MapError
    from twr.planner.map_file import load_map

    try:
        return load_map(path)
    except MapError as exc:
        raise CliError(f"--map {path}: {exc}", code=exc.code, field=exc.field) from exc


def _override_start(doc: dict[str, Any], args: argparse.Namespace) -> dict[str, Any]:
    """The scenario with the command line's start state on top of its own."""
    doc = dict(doc)
    if args.start_heading is not None or args.start_speed is not None:
        start = dict(doc.get("start") or {})
        if args.start_heading is not None:
            start["heading"] = args.start_heading
        if args.start_speed is not None:
            start["speed"] = args.start_speed
        doc["start"] = start
    return doc


def _write_trajectory(traj: Any, out: str, rate: float) -> str:
    path = Path(out)
    sample_rate = rate if rate > 0.0 else None
    try:
        if path.suffix.lower() in (".msgpack", ".mpk", ".msgp"):
            path.write_bytes(traj.to_msgpack(sample_rate))
            kind = "msgpack"
        else:
            path.write_text(traj.to_json(sample_rate), encoding="utf-8")
            kind = "JSON"
    except OSError as exc:
        raise CliError(f"--out: cannot write {path} ({exc.strerror or exc})",
                       code="unwritable_file", field="out") from exc
    return f"{path} ({kind})"


def _write_plot(traj: Any, out: str, label: str, case: str | None,
                paper_rbar_p: float | None) -> None:
    from twr.services.tools import plot

    title = f"Case {case}" if case else label
    try:
        plot.plot_trajectory(
            traj, out, title=title, paper_rbar_p=paper_rbar_p,
        )
    except (OSError, ValueError) as exc:
        raise CliError(f"--plot: cannot write {out} ({exc})", code="unwritable_file",
                       field="plot") from exc


def summary_text(
    traj: Any, label: str, *, case: str | None = None, written: str | None = None,
    rate: float | None = None, paper_rbar_p: float | None = None,
) -> str:
    """The one-paragraph summary printed by ``twr plan``."""
    m = traj.metrics()
    kinds = traj.segment_kinds()
    counts = ", ".join(f"{kinds.count(k)} {k}" for k in dict.fromkeys(kinds))
    replans = traj.info.get("replans") or []
    plans = f" over {len(replans)} plans" if len(replans) > 1 else ""
    text = (
        f"{'Case ' + case if case else label}: {len(kinds)} segments ({counts}), "
        f"duration {m.duration:.3f} s, Rbar_p {100.0 * m.rbar_p:.1f} %"
    )
    if paper_rbar_p is not None:
        text += f" (paper: {100.0 * paper_rbar_p:.1f} %)"
    text += (
        f", Rbar_v {100.0 * m.rbar_v:.1f} %, Rbar_tau {100.0 * m.rbar_tau:.1f} %, "
        f"max R_v {m.R_v_max:.3f}, max R_tau {m.R_tau_max:.3f}; "
        f"planning time {1e3 * traj.planning_time:.2f} ms{plans}; mode {traj.mode}, "
        f"robot {traj.robot.name}."
    )
    if written:
        samples = f"{rate:g} Hz samples" if rate else "no samples"
        text += f" Wrote {written}, {samples}."
    return text


# ---------------------------------------------------------------------- Zenoh helpers
class _Session:
    """``with _Session(args) as z:`` opens a Zenoh session or raises a CliError (exit 4)."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.session: Any = None

    def __enter__(self) -> Any:
        import zenoh

        from twr.services.runtime.flags import config_from_args

        try:
            conf = config_from_args(self.args)
        except (ValueError, zenoh.ZError) as exc:
            raise CliError(f"bad Zenoh configuration: {exc}", code="invalid_config") from exc
        try:
            self.session = zenoh.open(conf)
        except zenoh.ZError as exc:
            where = ", ".join(self.args.zenoh_connect or []) or "the configured endpoints"
            raise CliError(
                f"cannot connect to Zenoh at {where}: {exc}", code="unreachable",
                exit_code=EXIT_UNREACHABLE, hint=NOT_RUNNING_HINT,
            ) from exc
        return self.session

    def __exit__(self, *_exc: object) -> None:
        if self.session is not None:
            with contextlib.suppress(Exception):  # closing must not mask the outcome
                self.session.close()


def _decode(payload: Any) -> Any:
    from twr.services import wire

    raw = payload.to_bytes() if hasattr(payload, "to_bytes") else bytes(payload)
    try:
        return wire.decode(raw)[0]
    except wire.DecodeError:
        return raw.decode("utf-8", errors="replace")


def query(session: Any, selector: str, *, payload: bytes | None = None,
          timeout: float = DEFAULT_TIMEOUT) -> list[tuple[str, bool, Any]]:
    """All replies of a get as ``(key, ok, value)``; bounded by ``timeout`` seconds."""
    import zenoh

    kwargs: dict[str, Any] = {"timeout": timeout}
    if payload is not None:
        kwargs["payload"] = payload
        kwargs["encoding"] = zenoh.Encoding.APPLICATION_JSON
    out: list[tuple[str, bool, Any]] = []
    for reply in session.get(selector, **kwargs):
        if reply.ok is not None:
            sample = reply.ok
            out.append((str(sample.key_expr), True, _raw_or_decoded(sample)))
        else:
            value = _decode(reply.err.payload)
            if isinstance(value, str) and value.strip().lower() == "timeout":
                continue  # zenoh's own error reply when the query timed out: "no reply"
            out.append(("", False, value))
    return out


def _raw_or_decoded(sample: Any) -> Any:
    if "csv" in str(sample.encoding):
        return sample.payload.to_bytes().decode("utf-8", errors="replace")
    return _decode(sample.payload)


def _error_of(value: Any) -> tuple[str, str, str | None]:
    """(code, message, field) of a reply_err body (``{"error": {...}}``) or of raw text."""
    if isinstance(value, dict):
        err = value.get("error", value)
        if isinstance(err, dict):
            return (str(err.get("code") or "error"), str(err.get("message") or err),
                    err.get("field"))
    return "error", str(value), None


def _raise_reply_err(value: Any) -> None:
    code, message, field = _error_of(value)
    raise CliError(message, code=code, exit_code=EXIT_REJECTED, field=field)


def _no_reply(what: str, timeout: float) -> CliError:
    return CliError(f"no reply from {what} within {timeout:g} s", code="timeout",
                    exit_code=EXIT_UNREACHABLE, hint=NOT_RUNNING_HINT)


KEY_CHUNK_FORBIDDEN = set("/*$?#")


def _chunk(value: str, option: str) -> str:
    """A robot id, prefix or plan id: one non-empty key chunk without Zenoh wildcards."""
    if not value or KEY_CHUNK_FORBIDDEN & set(value):
        raise CliError(f"{option} must be a non-empty key chunk without '/', '*', '$', '?' "
                       f"or '#', got {value!r}", code="invalid_argument",
                       field=option.lstrip("-"))
    return value


def _check_keys(args: argparse.Namespace) -> None:
    _chunk(args.prefix, "--prefix")
    if getattr(args, "robot", None) is not None:
        _chunk(args.robot, "--robot")
    if getattr(args, "plan", None) is not None:
        _chunk(args.plan, "--plan")


def _timeout(args: argparse.Namespace) -> float:
    _check_keys(args)
    t = args.timeout
    if not (math.isfinite(t) and t > 0.0):
        raise CliError(f"--timeout must be a number > 0, got {t!r}", code="invalid_argument",
                       field="timeout")
    return float(t)


# ---------------------------------------------------------------------- twr send / stop
SIMPLIFY_HELP = ("reduce a dense path (a pose every few cm, as Nav2 plans) to its corners, "
                 "every point within M of the result (Douglas-Peucker)")


def _simplified(points: list[list[float]], tolerance: float | None) -> list[list[float]]:
    """``--simplify TOL``: a dense path (a pose every few centimetres) reduced to its corners,
    every given point within TOL of the result (twr.planner.waypoints.simplify)."""
    if tolerance is None:
        return points
    from twr.planner.waypoints import simplify

    if not tolerance >= 0.0:
        raise CliError(f"--simplify must be a finite number >= 0 [m], got {tolerance!r}",
                       code="invalid_argument", field="simplify")
    out = simplify(points, tolerance).tolist()
    print(f"simplified {len(points)} points to {len(out)} within {tolerance:g} m",
          file=sys.stderr)
    return out


def goal_body(args: argparse.Namespace) -> dict[str, Any]:
    """The goal message of ``twr send`` (docs/WIRE.md)."""
    points = _points(_json_or_file(args.points, "--points"), "--points")
    for i, p in enumerate(points):
        if not all(math.isfinite(v) for v in p):
            raise CliError(f"--points[{i}] must be finite numbers, got {p!r}",
                           code="invalid_waypoints", field=f"points[{i}]")
    points = _simplified(points, args.simplify)
    body: dict[str, Any] = {"points": points, **_goal_values(args),
                            "append": bool(args.append), "execute": not args.dry_run}
    if args.id is not None:
        body["id"] = args.id
    return body


def cmd_send(args: argparse.Namespace) -> int:
    from twr.services.wire import Keys, encode

    timeout = _timeout(args)
    body = goal_body(args)
    key = Keys(args.robot, args.prefix).plan
    with _Session(args) as z:
        replies = query(z, key, payload=encode(body), timeout=timeout)
    if not replies:
        raise _no_reply(f"the planner on {key}", timeout)
    _, ok, value = replies[0]
    if not ok:
        _raise_reply_err(value)
    if args.json:
        print(json.dumps(value, indent=2))
    else:
        print(plan_summary_text(value, dry_run=args.dry_run))
    return EXIT_OK


def plan_summary_text(s: Any, *, dry_run: bool = False) -> str:
    """One line for a plan summary reply (docs/WIRE.md)."""
    if not isinstance(s, dict):
        return str(s)
    state = "planned (dry run, not executed)" if dry_run else "accepted"
    goal = s.get("goal")
    goal_txt = (f", goal ({goal[0]:.3f}, {goal[1]:.3f}, yaw {goal[2]:.3f})"
                if isinstance(goal, list) and len(goal) == 3 else "")
    fallback = (f"; fell back to paper: {s['fallback']}" if s.get("fallback") else "")
    return (
        f"plan {s.get('plan_id', '?')} {state} for {s.get('robot', '?')}: "
        f"duration {_fmt(s.get('duration'))} s, Rbar_p {_pct(s.get('rbar_p'))}, "
        f"planning time {_fmt(s.get('planning_time_ms'))} ms, {s.get('segments', '?')} "
        f"segments, t0 {_fmt(s.get('t0'))} s{goal_txt}{fallback}"
    )


def cmd_stop(args: argparse.Namespace) -> int:
    from twr.services.wire import Keys

    timeout = _timeout(args)
    keys = Keys(args.robot, args.prefix)
    with _Session(args) as z:
        alive = [str(r.ok.key_expr) for r in
                 z.liveliness().get(f"{args.prefix}/*/alive/planner", timeout=timeout)
                 if r.ok is not None]
        z.put(keys.stop, b"{}")
    if not alive:
        raise CliError(f"stop sent on {keys.stop}, but no planner is alive to receive it",
                       code="no_planner", exit_code=EXIT_UNREACHABLE, hint=NOT_RUNNING_HINT)
    print(f"stop sent to {args.robot} ({keys.stop})")
    return EXIT_OK


MAP_EVENTS = ("map_accepted", "map_rejected", "map_cleared")


def cmd_map(args: argparse.Namespace) -> int:
    """Put a map on ``{prefix}/{robot}/map`` (or delete it) and wait for the planner's
    answer (a ``map_accepted`` / ``map_rejected`` / ``map_cleared`` event)."""
    import queue

    from twr.services.wire import MSGPACK, Keys, decode, encode
    from twr.services.wire.maps import map_message

    timeout = _timeout(args)
    if (args.file is None) == (not args.clear):
        raise CliError("give a map FILE.yaml or --clear", code="usage", field="file")
    payload = None
    if args.file is not None:
        payload = encode(map_message(_load_map(args.file)), MSGPACK)
    keys = Keys(args.robot, args.prefix)
    answers: queue.Queue = queue.Queue()

    def on_event(sample: Any) -> None:
        try:
            msg = decode(sample.payload.to_bytes())[0]
        except ValueError:
            return
        if isinstance(msg, dict) and msg.get("type") in MAP_EVENTS:
            answers.put(msg)

    import zenoh

    with _Session(args) as z:
        sub = z.declare_subscriber(keys.events, on_event)
        try:
            if payload is None:
                z.delete(keys.map)
            else:
                z.put(keys.map, payload, encoding=zenoh.Encoding(MSGPACK),
                      congestion_control=zenoh.CongestionControl.BLOCK)
            try:
                msg = answers.get(timeout=timeout)
            except queue.Empty:
                raise _no_reply(f"the planner on {keys.map}", timeout) from None
        finally:
            sub.undeclare()
    if args.json:
        print(json.dumps(msg, indent=2))
    if msg["type"] == "map_rejected":
        _raise_reply_err(msg)
    if not args.json:
        if msg["type"] == "map_cleared":
            print(f"map of {args.robot} cleared" if msg.get("had_map") else
                  f"{args.robot} had no map")
        else:
            m = msg.get("map", {})
            print(f"map accepted for {args.robot}: {m.get('width')} x {m.get('height')} cells "
                  f"of {m.get('resolution')} m, {m.get('occupied')} occupied, "
                  f"{m.get('unknown')} unknown")
    return EXIT_OK


# ---------------------------------------------------------------------- twr metrics
PLAN_TABLE = ("plan_id", "outcome", "duration", "segments", "rbar_p_planned",
              "rbar_p_measured", "R_tau_max", "violations", "collisions", "planning_time_ms",
              "max_pos_error_m")
SUMMARY_TABLE = ("robot", "plans", "rejected", "last_goal.plan_id", "last_goal.outcome",
                 "rbar_p_measured_mean", "max_R_tau", "planning_time_ms.p50",
                 "planning_time_ms.p99", "max_tracking_error_m", "violations", "collisions")


def cmd_metrics(args: argparse.Namespace) -> int:
    timeout = _timeout(args)
    if args.all and args.robot:
        raise CliError("give either --robot or --all", code="usage", field="robot")
    if not args.all and not args.robot:
        raise CliError("give --robot ROBOT or --all", code="usage", field="robot")
    robot = "*" if args.all else args.robot
    base = f"{args.prefix}/{robot}/metrics"
    if args.plan:
        key = f"{base}/plans/{args.plan}"
    elif args.plans or args.csv:
        key = f"{base}/plans"
    else:
        key = base
    selector = f"{key}?format=csv" if args.csv else key
    with _Session(args) as z:
        replies = query(z, selector, timeout=timeout)
    if not replies:
        raise _no_reply(f"the monitor on {key}", timeout)
    errors = [v for _, ok, v in replies if not ok]
    oks = sorted(((k, v) for k, ok, v in replies if ok), key=lambda kv: kv[0])
    if errors and not oks:
        _raise_reply_err(errors[0])
    if args.csv:
        for i, (_, text) in enumerate(oks):
            lines = str(text).splitlines()
            print("\n".join(lines if i == 0 else lines[1:]))
    elif args.json:
        values = [v for _, v in oks]
        print(json.dumps(values if robot == "*" else values[0], indent=2))
    else:
        print(_metrics_text(oks, args))
    for err in errors:
        code, message, _ = _error_of(err)
        print(f"warning: {code}: {message}", file=sys.stderr)
    return EXIT_OK


def _metrics_text(oks: list[tuple[str, Any]], args: argparse.Namespace) -> str:
    if args.plan:
        return "\n\n".join(_kv_text(v) for _, v in oks)
    if args.plans:
        blocks = []
        for key, v in oks:
            rows = v if isinstance(v, list) else [v]
            blocks.append(f"{key}: {len(rows)} plan(s)\n" + table(rows, PLAN_TABLE))
        return "\n\n".join(blocks)
    if args.all:
        return table([v for _, v in oks], SUMMARY_TABLE)
    return "\n\n".join(_kv_text(v) for _, v in oks)


def _flatten(value: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(value, dict):
        out: dict[str, Any] = {}
        for k, v in value.items():
            out.update(_flatten(v, f"{prefix}{k}."))
        return out
    return {prefix.rstrip("."): value}


def _is_wall(key: str) -> bool:
    last = key.rsplit(".", 1)[-1]
    return last == "wall" or last.startswith("wall_")


def _cell_of(key: str, value: Any) -> str:
    """A cell; Unix wall-clock fields (wall, wall_*) as UTC times."""
    if _is_wall(key) and isinstance(value, int | float) and not isinstance(value, bool):
        import datetime as dt

        try:
            stamp = dt.datetime.fromtimestamp(float(value), tz=dt.UTC)
        except (OverflowError, OSError, ValueError):
            return _cell(value)
        return stamp.strftime("%Y-%m-%d %H:%M:%S.%f")[:-3] + "Z"
    return _cell(value)


def _kv_text(value: Any) -> str:
    if not isinstance(value, dict):
        return json.dumps(value, indent=2)
    value = dict(value)
    series = value.pop("series", None)
    flat = _flatten(value)
    if isinstance(series, dict):
        flat["series"] = f"{len(series.get('t') or [])} samples (use --json)"
    width = max((len(k) for k in flat), default=0)
    return "\n".join(f"{k:<{width}}  {_cell_of(k, v)}" for k, v in flat.items())


def table(rows: Sequence[Any], columns: Sequence[str]) -> str:
    """A plain-text table of dicts (nested keys with dots); missing values shown as '-'."""
    flat = [_flatten(r) if isinstance(r, dict) else {"value": r} for r in rows]
    cells = [[_cell_of(c, r.get(c)) for c in columns] for r in flat]
    widths = [max([len(c)] + [len(row[i]) for row in cells]) for i, c in enumerate(columns)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(columns, widths, strict=True))]
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)) for row in cells]
    return "\n".join(lines)


def _cell(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, list | dict):
        return json.dumps(value, separators=(",", ":"))
    return str(value)


def _fmt(value: Any) -> str:
    return f"{value:.3f}" if isinstance(value, int | float) and not isinstance(value, bool) \
        else "?"


def _pct(value: Any) -> str:
    return f"{100.0 * value:.1f} %" if isinstance(value, int | float) else "?"


# ---------------------------------------------------------------------- twr status
SERVICES = ("planner", "simulator", "monitor")


def cmd_status(args: argparse.Namespace) -> int:
    from twr.services.wire import robot_of

    timeout = _timeout(args)
    robot = args.robot or "*"
    with _Session(args) as z:
        tokens = [str(r.ok.key_expr) for r in
                  z.liveliness().get(f"{args.prefix}/*/alive/*", timeout=timeout)
                  if r.ok is not None]
        if args.robot:  # this robot, and the service instances (_planner, _monitor)
            tokens = [t for t in tokens
                      if (r := robot_of(t, args.prefix)) == args.robot or r.startswith("_")]
        summaries: dict[str, Any] = {}
        if any(t.endswith("/alive/monitor") for t in tokens):
            for key, ok, value in query(z, f"{args.prefix}/{robot}/metrics", timeout=timeout):
                if ok and isinstance(value, dict):
                    summaries[str(value.get("robot") or robot_of(key, args.prefix))] = value
    alive: dict[str, set[str]] = {}  # robot (or _instance) -> services
    for key in tokens:
        parts = key.split("/")
        if len(parts) >= 4 and parts[2] == "alive":
            alive.setdefault(robot_of(key, args.prefix), set()).add(parts[3])
    if not alive:
        raise CliError(f"no service is alive under {args.prefix}/{robot}", code="no_services",
                       exit_code=EXIT_UNREACHABLE, hint=NOT_RUNNING_HINT)
    if args.json:
        print(json.dumps({"alive": {k: sorted(v) for k, v in sorted(alive.items())},
                          "metrics": summaries}, indent=2))
        return EXIT_OK
    running = sorted(set().union(*alive.values()))
    instances = sorted(k for k in alive if k.startswith("_"))
    robots = sorted(set(k for k in alive if not k.startswith("_")) | set(summaries))
    print(f"services alive: {', '.join(running) or '-'}"
          + (f" (instances: {', '.join(instances)})" if instances else ""))
    if not robots:
        print("robots: none seen yet")
        return EXIT_OK
    rows = []
    for name in robots:
        s = summaries.get(name, {})
        last = s.get("last_goal") or {}
        row: dict[str, Any] = {"robot": name}
        for svc in SERVICES:
            row[svc] = svc in alive.get(name, set())
        row.update({"plans": s.get("plans"), "last plan": last.get("plan_id"),
                    "outcome": last.get("outcome"), "status": s.get("status"),
                    "violations": s.get("violations")})
        rows.append(row)
    print(table(rows, ("robot", *SERVICES, "status", "plans", "last plan", "outcome",
                       "violations")))
    return EXIT_OK


# ---------------------------------------------------------------------- twr up
def run_up(argv: Sequence[str]) -> int:
    """``twr up``: the launcher's options and entry point, imported only here."""
    try:
        from twr.services.tools import launcher
    except ImportError as exc:
        print(f"error: unavailable: twr up needs twr.services.tools.launcher ({exc})",
              file=sys.stderr)
        return EXIT_USAGE
    parser = argparse.ArgumentParser(
        prog="twr up", description="Start the router, planner, simulator and monitor."
    )
    launcher.add_up_arguments(parser)
    try:
        args = parser.parse_args(list(argv))
    except SystemExit as exc:
        return _exit_code(exc)
    return int(launcher.run_up(args))


# ---------------------------------------------------------------------- parser
def _zenoh_parent() -> argparse.ArgumentParser:
    from twr.services.runtime.flags import add_zenoh_args
    from twr.services.wire import DEFAULT_PREFIX

    parent = argparse.ArgumentParser(add_help=False)
    add_zenoh_args(parent, default_mode="client", mode_flags=("--zenoh-mode",))
    parent.add_argument("--prefix", default=DEFAULT_PREFIX,
                        help=f"key prefix (default {DEFAULT_PREFIX})")
    parent.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT, metavar="S",
                        help=f"seconds to wait for replies (default {DEFAULT_TIMEOUT:g})")
    parent.add_argument("--json", action="store_true", help="print the raw replies as JSON")
    return parent


def build_parser() -> argparse.ArgumentParser:
    from twr.planner.scenario import CASES
    from twr.planner.schema import MAX_DURATION

    parser = argparse.ArgumentParser(
        prog="twr",
        description="Near-time-optimal trajectories for differential-drive robots "
        "(J. Kim, IEEE TIE 2020): plan offline, or talk to the Zenoh services.",
        epilog="exit codes: 0 ok, 2 usage/bad input, 3 rejected by the planner, "
        "4 no connection / no reply",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    # plan
    p = sub.add_parser(
        "plan", help="plan offline and export the trajectory (and a figure)",
        description="Plan a trajectory offline. The first way-point is the start position; "
        "the others are passed in order (the last is the goal). Or run a paper case / a "
        "scenario file (way-points arriving at given times, replanned online).",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--waypoints", metavar="JSON|FILE",
                     help="[[x0, y0], [x1, y1], ...] inline or a JSON file; first = start")
    src.add_argument("--case", type=str.upper, choices=CASES,
                     help="a paper case (planner/scenarios/case_<N>.json)")
    src.add_argument("--scenario", metavar="FILE", help="a scenario JSON file")
    p.add_argument("--start-heading", type=float, default=None, metavar="RAD",
                   help="start yaw (default: facing the first way-point)")
    p.add_argument("--start-speed", type=float, default=None, metavar="M_PER_S",
                   help="start speed along the heading (default 0)")
    _add_goal_flags(p)
    p.add_argument("--max-deviation", type=float, default=None, metavar="M",
                   help="choose r per corner for the least time within this distance of the "
                   "way-point polyline (--waypoints only)")
    p.add_argument("--simplify", type=float, default=None, metavar="M",
                   help=SIMPLIFY_HELP + " (--waypoints only; the start is kept)")
    p.add_argument("--rate", type=float, default=100.0, metavar="HZ",
                   help="sample rate of the exported samples (default 100; 0: none; "
                   f"at most {MAX_RATE:g})")
    p.add_argument("--max-duration", type=float, default=MAX_DURATION, metavar="S",
                   help="refuse plans longer than this many seconds (default "
                   f"{MAX_DURATION:g}); metrics and exports cost memory per second")
    p.add_argument("--robot", default=None, metavar="FILE.toml",
                   help="robot parameter file (default: the shipped burger.toml)")
    p.add_argument("--map", default=None, metavar="FILE.yaml",
                   help="a map in ROS map_server's format (YAML + PGM/PNG): the plan keeps "
                   "the robot's footprint plus --inflation clear of its occupied cells and "
                   "slows down near unknown ones (--waypoints only)")
    p.add_argument("--out", default=None, metavar="FILE",
                   help="trajectory document to write (.json, or .msgpack)")
    p.add_argument("--plot", default=None, metavar="FILE.png",
                   help="figure: path with footprints, wheel speeds, torques, R_p(t)")
    p.set_defaults(func=cmd_plan)

    zparent = _zenoh_parent()

    # send
    p = sub.add_parser(
        "send", parents=[zparent], help="send a goal to the planner service",
        description="Zenoh get on {prefix}/{robot}/plan with a goal; prints the plan "
        "summary or the planner's error. The goal's options are twr plan's flags "
        "(--mode is the timing law; --zenoh-mode the Zenoh session mode).",
    )
    p.add_argument("--robot", required=True, help="robot id, e.g. r1")
    p.add_argument("--points", required=True, metavar="JSON|FILE",
                   help="way-points [[x, y], ...] to pass, the last is the goal")
    _add_goal_flags(p)
    p.add_argument("--append", action="store_true",
                   help="append to the way-points of the current plan")
    p.add_argument("--id", default=None, help="client id echoed in the summary")
    p.add_argument("--dry-run", action="store_true", help="plan only, do not execute")
    p.add_argument("--simplify", type=float, default=None, metavar="M", help=SIMPLIFY_HELP)
    p.set_defaults(func=cmd_send)

    # stop
    p = sub.add_parser("stop", parents=[zparent], help="stop a robot along its path",
                       description="Put on {prefix}/{robot}/stop.")
    p.add_argument("--robot", required=True, help="robot id, e.g. r1")
    p.set_defaults(func=cmd_stop)

    # map
    p = sub.add_parser(
        "map", parents=[zparent], help="give a robot's planner a map, or clear it",
        description="Put a map_server map (YAML + PGM/PNG) on {prefix}/{robot}/map, or "
        "delete it with --clear; waits for the planner's map_accepted / map_rejected event.",
    )
    p.add_argument("--robot", required=True, help="robot id, e.g. r1")
    p.add_argument("file", nargs="?", default=None, metavar="FILE.yaml", help="the map")
    p.add_argument("--clear", action="store_true", help="remove the robot's map")
    p.set_defaults(func=cmd_map)

    # metrics
    p = sub.add_parser(
        "metrics", parents=[zparent], help="query the monitor's metrics",
        description="Get {prefix}/{robot}/metrics (summary), .../metrics/plans (--plans), "
        ".../metrics/plans/<id> (--plan ID); --all asks every robot.",
    )
    who = p.add_mutually_exclusive_group()
    who.add_argument("--robot", default=None, help="robot id, e.g. r1")
    who.add_argument("--all", action="store_true", help="every robot the monitor knows")
    what = p.add_mutually_exclusive_group()
    what.add_argument("--plans", action="store_true", help="the list of plans")
    what.add_argument("--plan", default=None, metavar="ID", help="one plan in detail")
    what.add_argument("--csv", action="store_true", help="the plans table as CSV")
    p.set_defaults(func=cmd_metrics)

    # status
    p = sub.add_parser("status", parents=[zparent], help="services and robots alive",
                       description="Liveliness of {prefix}/*/alive/* and each robot's "
                       "summary from the monitor.")
    p.add_argument("--robot", default=None, help="only this robot")
    p.set_defaults(func=cmd_status)

    # up (options come from twr.services.tools.launcher, parsed separately: see main)
    sub.add_parser("up", add_help=False, help="start the router and the services "
                   "(twr up --help for its options)")
    sub.add_parser("record", add_help=False, help="record a run as a rosbag2 (MCAP): ROS "
                   "topics and the plans' metrics (twr record --help)")
    sub.add_parser("demo", add_help=False, help="start everything, drive Cases I-III "
                   "through the wire, print metrics, write plots (twr demo --help)")
    return parser


def _exit_code(exc: SystemExit) -> int:
    code = exc.code
    if code is None:
        return EXIT_OK
    return code if isinstance(code, int) else EXIT_USAGE


def _report(code: str, message: str, field: str | None = None,
            hint: str | None = None) -> None:
    print(f"error: {code}: {message}", file=sys.stderr)
    if field and field not in message:
        print(f"  field: {field}", file=sys.stderr)
    if hint:
        print(hint, file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``twr`` console script; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "up":
        return run_up(argv[1:])
    if argv and argv[0] == "record":
        from twr.services.tools.record import main as record_main

        return record_main(argv[1:])
    if argv and argv[0] == "demo":
        from twr.services.tools.demo import main as demo_main

        return demo_main(argv[1:])
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return _exit_code(exc)
    from twr.planner.errors import PlannerError

    try:
        return int(args.func(args))
    except PlannerError as exc:
        _report(exc.code, str(exc), exc.field)
        return EXIT_REJECTED
    except CliError as exc:
        _report(exc.code, str(exc), exc.field, exc.hint)
        return exc.exit_code
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        if type(exc).__module__.split(".")[0] == "zenoh":  # zenoh.ZError from a Zenoh call
            _report("zenoh_error", str(exc), hint=NOT_RUNNING_HINT)
            return EXIT_UNREACHABLE
        raise


if __name__ == "__main__":
    sys.exit(main())
