"""The navigator's settings and command line (``twr-navigator``)."""

from __future__ import annotations

import argparse
from dataclasses import dataclass

from twr.planner.robot import load_robot
from twr.planner.timing_laws import MODES
from twr.services import wire
from twr.services.runtime.daemon import add_daemon_args, non_negative, positive
from twr.services.runtime.flags import add_zenoh_args

from .core import CoreSettings

DEFAULT_MARGIN = 0.08  # [m] beyond the footprint: the planner's corners cut inside the route


@dataclass(frozen=True)
class NavigatorSettings:
    """One navigator process: its robots, the core's settings and the shell's periods."""

    robots: tuple[str, ...] = ("r1",)
    prefix: str = wire.DEFAULT_PREFIX
    core: CoreSettings = CoreSettings()
    tick_period: float = 0.05  # [s wall] the shell's periodic check
    plan_timeout: float = 10.0  # [s wall] for the planner's reply to a route
    publish_map: float = 0.0  # [s wall] between map views on .../navigator/map; 0: none
    mode: str | None = None  # timing law of the routes' plans (None: the planner's default)


def build_parser() -> argparse.ArgumentParser:
    d = NavigatorSettings()  # (the defaults' one home: the settings' own)
    c = d.core
    p = argparse.ArgumentParser(
        prog="twr-navigator",
        description="Navigator: a destination on twr/<robot>/goal becomes way-points for the "
        "planner, routed on a map built from the robot's laser scans (docs/NAVIGATOR.md).")
    p.add_argument("--robot-id", action="append", default=None, metavar="ID",
                   help=f"robot to navigate (repeat for several; default {', '.join(d.robots)})")
    p.add_argument("--prefix", default=d.prefix, help=f"key prefix (default {d.prefix})")
    p.add_argument("--robot-file", default=None, help="robot TOML (its footprint radius)")
    p.add_argument("--inflation", type=positive, default=None, metavar="M",
                   help="the route keeps this far from occupied cells (default: the robot's "
                   f"footprint radius + {DEFAULT_MARGIN} m)")
    p.add_argument("--resolution", type=positive, default=c.resolution, metavar="M",
                   help=f"cell size of a map without a prior (default {c.resolution:g} m)")
    p.add_argument("--extent", type=positive, default=c.extent, metavar="M",
                   help="side of the square mapped around the start without a prior "
                   f"(default {c.extent:g} m)")
    p.add_argument("--tolerance", type=positive, default=c.tolerance, metavar="M",
                   help=f"distance to the goal that counts as reached (default {c.tolerance:g} m)")
    p.add_argument("--replan-period", type=positive, default=c.min_period, metavar="S",
                   help=f"least sim time between two routes sent (default {c.min_period:g} s)")
    p.add_argument("--improve-period", type=positive, default=c.improve_period, metavar="S",
                   help="sim time between searches for a shorter route "
                   f"(default {c.improve_period:g} s)")
    p.add_argument("--improve-gain", type=non_negative, default=c.improve_gain, metavar="F",
                   help="a new route replaces the current one when it is this much cheaper "
                   f"(default {c.improve_gain:g})")
    p.add_argument("--publish-map", type=non_negative, default=d.publish_map, metavar="S",
                   help="publish the navigator's map on twr/<robot>/navigator/map every S "
                   f"wall seconds (default {d.publish_map:g}: never)")
    # (--mode is the Zenoh session's, as in every daemon.)
    p.add_argument("--timing-law", choices=MODES, default=None,
                   help="timing law (a goal's mode) of the routes the navigator sends "
                   "(default: the planner's, paper; optimal gives curves a variable speed)")
    add_daemon_args(p)
    add_zenoh_args(p)
    return p


def settings_from_args(args: argparse.Namespace) -> NavigatorSettings:
    robot = load_robot(args.robot_file)
    inflation = args.inflation if args.inflation is not None else \
        robot.footprint + DEFAULT_MARGIN
    core = CoreSettings(footprint=robot.footprint, inflation=inflation,
                        resolution=args.resolution, extent=args.extent,
                        tolerance=args.tolerance, min_period=args.replan_period,
                        improve_period=args.improve_period, improve_gain=args.improve_gain)
    return NavigatorSettings(robots=tuple(args.robot_id or NavigatorSettings().robots),
                             prefix=args.prefix,
                             core=core, publish_map=args.publish_map, mode=args.timing_law)
