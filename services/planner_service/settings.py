"""The settings of a planner instance and the command line that makes them (``twr-planner``).

The defaults are the :class:`Settings` field defaults; the parser shows and uses them.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import dataclass

from twr.planner.schema import MAX_DURATION
from twr.services.runtime.daemon import add_daemon_args, non_negative, positive
from twr.services.runtime.flags import add_zenoh_args
from twr.services.wire import DEFAULT_PREFIX, JSON, MSGPACK


@dataclass(frozen=True)
class Settings:
    """One planner instance: the robots it serves, its reference grid and stream, the lead
    of new plans and its limits."""

    prefix: str = DEFAULT_PREFIX
    robots: str = "*"  # one key chunk: the robots this instance serves
    ref_rate: float = 200.0  # [Hz] of the reference samples
    preview: float = 0.4  # [s] of samples per wheels/ref message
    publish_rate: float = 20.0  # each sample is in preview/period = 8 messages
    lead: float = 0.06  # [s] a new plan starts at least this far ahead of the sim clock
    max_duration: float = MAX_DURATION  # [s] longer plans are refused
    doc_workers: int = 1  # processes building trajectory documents; 0: the follow-up thread
    trajectory_format: str = MSGPACK  # of the trajectory message: packed msgpack, or JSON

    @property
    def dt(self) -> float:
        return 1.0 / self.ref_rate

    @property
    def window(self) -> int:
        """Samples per wheels/ref message (at least one)."""
        return max(1, round(self.preview * self.ref_rate))

    def key(self, suffix: str) -> str:
        return f"{self.prefix}/{self.robots}/{suffix}"

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Settings:
        return cls(prefix=args.prefix, robots=args.robots, ref_rate=args.ref_rate,
                   preview=args.preview, publish_rate=args.publish_rate, lead=args.lead,
                   max_duration=args.max_duration, doc_workers=max(0, args.doc_workers),
                   trajectory_format=JSON if args.trajectory_format == "json" else MSGPACK)






def build_parser() -> argparse.ArgumentParser:
    d = Settings
    parser = argparse.ArgumentParser(
        prog="twr-planner",
        description="Trajectory planner service: goals on {prefix}/<robot>/waypoints or "
        "plan, wheel references on {prefix}/<robot>/wheels/ref.",
    )
    parser.add_argument("--robot-file", default=None,
                        help="robot parameter TOML (default: the shipped burger.toml)")
    parser.add_argument("--prefix", default=d.prefix, help=f"key prefix (default {d.prefix})")
    parser.add_argument("--robots", default=d.robots, metavar="KEYEXPR",
                        help=f"robot ids this instance serves, one key chunk (default "
                        f"'{d.robots}')")
    parser.add_argument("--ref-rate", type=positive, default=d.ref_rate, metavar="HZ",
                        help=f"reference sample rate (default {d.ref_rate:g} Hz, dt "
                        f"{1.0 / d.ref_rate:g} s)")
    parser.add_argument("--preview", type=positive, default=d.preview, metavar="SECONDS",
                        help=f"preview window per wheels/ref message (default {d.preview:g} s: "
                        "the robot keeps references through a stall of the planner or the "
                        "network of about 0.3 s)")
    parser.add_argument("--publish-rate", type=positive, default=d.publish_rate, metavar="HZ",
                        help=f"wheels/ref messages per second per robot (default "
                        f"{d.publish_rate:g})")
    parser.add_argument("--lead", type=non_negative, default=d.lead, metavar="SECONDS",
                        help="a new plan starts at least this far ahead of the estimated sim "
                        f"time, more on a loaded machine (default {d.lead:g} s)")
    parser.add_argument("--max-duration", type=positive, default=d.max_duration,
                        metavar="SECONDS", help="refuse plans longer than this (default "
                        f"{d.max_duration:g} s)")
    parser.add_argument("--doc-workers", type=int, default=d.doc_workers, metavar="N",
                        help=f"processes that build the trajectory documents (default "
                        f"{d.doc_workers}; 0 = in the planner's own follow-up thread)")
    parser.add_argument("--trajectory-format", choices=["msgpack", "json"], default="msgpack",
                        help="encoding of the trajectory messages: msgpack with packed float64 "
                        "samples (default), or JSON (lists; several times the CPU for the "
                        "planner and every subscriber, docs/WIRE.md)")
    add_daemon_args(parser)
    add_zenoh_args(parser)
    return parser


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The command line; exit 2 (argparse) when ``--robots`` is not one key chunk."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if "/" in args.robots or not args.robots:
        parser.error("--robots must be one key chunk such as '*', 'r1' or 'r*'")
    return args
