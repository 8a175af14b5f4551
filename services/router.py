"""``twr-router``: a Zenoh router as a Python session (there is no ``zenohd`` on PyPI).

Listens on ``tcp/127.0.0.1:7447`` unless told otherwise (``--listen``, repeatable), prints
one line once it listens, and runs until SIGINT or SIGTERM, then closes the session and
exits 0.  It loads no plugins (no REST, no storages): it only routes.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

import zenoh

from twr.services.runtime.daemon import Daemon, add_daemon_args
from twr.services.runtime.flags import DEFAULT_ROUTER, add_zenoh_args, config_from_args

READY_MARK = "twr-router: listening on"
LOG = logging.getLogger("twr.router")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="twr-router",
        description="Zenoh router for the twr services (a Python session in router mode).",
    )
    add_daemon_args(parser)
    add_zenoh_args(parser, default_mode="router")
    return parser


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    args = build_parser().parse_args(argv)
    if args.zenoh_listen is None and not args.zenoh_config:
        args.zenoh_listen = [DEFAULT_ROUTER]
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    with Daemon(LOG, args.log_level) as daemon:
        try:
            session = daemon.open_session(config_from_args(args))
        except zenoh.ZError as exc:
            print(f"twr-router: cannot open the router session: {exc}", file=sys.stderr)
            return 1
        with session:
            where = ", ".join(args.zenoh_listen or []) or f"the endpoints of {args.zenoh_config}"
            print(f"{READY_MARK} {where} (zid {session.zid()}, mode {args.zenoh_mode})",
                  flush=True)
            while not daemon.stop.wait(0.5):
                pass
            print("twr-router: stopping", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
