"""Health check of one twr service: is its liveliness token visible through the router?

    python -m twr.services.tools.healthcheck --service planner --connect tcp/router:7447

Exit 0 when a token ``{prefix}/<robot>/alive/<service>`` exists (``--robot`` narrows it to
one robot; by default any robot, ``_planner`` and ``_monitor`` included), 1 when none does
or the router cannot be reached.  ``--service router`` only checks that a client session
opens.  Meant for Docker health checks, so it never waits for long.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

import zenoh

from twr.services.runtime.flags import add_zenoh_args, config_from_args
from twr.services.wire import DEFAULT_PREFIX

SERVICES = ("router", "planner", "simulator", "monitor", "bridge")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="twr-healthcheck",
        description="Exit 0 if the service's liveliness token is seen through the router.",
    )
    parser.add_argument("--service", required=True, choices=SERVICES)
    parser.add_argument("--prefix", default=DEFAULT_PREFIX)
    parser.add_argument("--robot", default="*", help="robot id (default: any)")
    parser.add_argument("--timeout", type=float, default=3.0, metavar="S",
                        help="seconds for connecting and for the liveliness query")
    parser.add_argument("--quiet", "-q", action="store_true")
    add_zenoh_args(parser, default_mode="client")
    return parser


def token_key(service: str, prefix: str = DEFAULT_PREFIX, robot: str = "*") -> str:
    return f"{prefix}/{robot}/alive/{service}"


def check(args: argparse.Namespace) -> tuple[bool, str]:
    conf = config_from_args(args)
    conf.insert_json5("connect/timeout_ms", str(int(args.timeout * 1000)))
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        return False, f"cannot reach the router: {exc}"
    with session:
        if args.service == "router":
            return True, "router reachable"
        key = token_key(args.service, args.prefix, args.robot)
        found = []
        for reply in session.liveliness().get(key, timeout=args.timeout):
            if reply.ok is not None:
                found.append(str(reply.ok.key_expr))
        if found:
            return True, f"alive: {', '.join(sorted(found))}"
        return False, f"no liveliness token {key}"


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    ok, message = check(args)
    if not args.quiet:
        print(f"{args.service}: {'healthy' if ok else 'unhealthy'}: {message}",
              file=sys.stdout if ok else sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
