"""One helper for the usual Zenoh flags of every program (--mode, --connect, --listen,
--config, --no-multicast-scouting, --cfg KEY:VALUE), as in zenoh-python's examples.

The ``twr`` command spells the session mode ``--zenoh-mode``: there ``--mode`` is the
timing law of a goal (``twr plan``, ``twr send``), as on the wire."""

from __future__ import annotations

import argparse
import json
from typing import Any

import zenoh

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"


def add_zenoh_args(parser: argparse.ArgumentParser, *, default_mode: str = "client",
                   mode_flags: tuple[str, ...] = ("--mode", "-m")) -> None:
    """The Zenoh flags, dests ``zenoh_*``; ``mode_flags`` spell the session mode's."""
    group = parser.add_argument_group("zenoh")
    group.add_argument(
        *mode_flags, dest="zenoh_mode", choices=["peer", "client", "router"],
        default=default_mode, help=f"zenoh session mode (default {default_mode})",
    )
    group.add_argument(
        "--connect", "-e", dest="zenoh_connect", action="append", default=None,
        metavar="ENDPOINT",
        help=f"endpoint to connect to (default {DEFAULT_ROUTER} in client mode)",
    )
    group.add_argument(
        "--listen", "-l", dest="zenoh_listen", action="append", default=None,
        metavar="ENDPOINT", help="endpoint to listen on",
    )
    group.add_argument(
        "--config", "-c", dest="zenoh_config", default=None, metavar="FILE",
        help="zenoh JSON5 configuration file (flags override it)",
    )
    group.add_argument(
        "--cfg", dest="zenoh_cfg", action="append", default=[], metavar="KEY:VALUE",
        help="insert a JSON5 value into the configuration, "
        "e.g. --cfg 'scouting/multicast/enabled:false'",
    )
    group.add_argument(
        "--no-multicast-scouting", dest="zenoh_no_multicast", action="store_true",
        help="disable multicast scouting (always do this in tests)",
    )


def config_from_args(args: argparse.Namespace, *, retry_connect: bool = False) -> zenoh.Config:
    return make_config(
        retry_connect=retry_connect,
        mode=args.zenoh_mode,
        connect=args.zenoh_connect,
        listen=args.zenoh_listen,
        config_file=args.zenoh_config,
        extra=args.zenoh_cfg,
        multicast=not args.zenoh_no_multicast,
    )


# Wheel references go at priority REAL_TIME, express (one message per batch): a streaming
# tick of a 20-robot fleet puts 20 of them at once, and with Zenoh's defaults (2 batches in
# the real-time queue of a link, a message dropped after 1 ms without a free batch) a link
# whose sender thread waits for the CPU drops some, on the planner's link and on the router's
# towards every subscriber, and runs of lost windows leave robots without references
# (docs/BENCHMARKS.md has the figures).  A deeper queue and a longer wait keep them (a
# --config file that sets other values keeps them; docker/router.json5 and the generated
# secure router config carry the same).
TX_QUEUE = {
    "transport/link/tx/queue/size/real_time": "16",
    "transport/link/tx/queue/congestion_control/drop/wait_before_drop": "10000",  # [us]
}


# Events are few and each one counts (the monitor opens and closes its records on them, a
# client waits for its goal's): a burst of them (a fuzzed or busy client) waits for the
# link's queue instead of being dropped, as Zenoh's default congestion control would.
EVENTS_CONGESTION = zenoh.CongestionControl.BLOCK


def tx_queue_tree() -> dict[str, Any]:
    """TX_QUEUE as the nested object of a JSON config file (a router config written for
    the router image, services/security.py)."""
    tree: dict[str, Any] = {}
    for key, value in TX_QUEUE.items():
        *path, leaf = key.split("/")
        node = tree
        for part in path:
            node = node.setdefault(part, {})
        node[leaf] = json.loads(value)
    return tree


def make_config(
    *,
    mode: str = "client",
    connect: list[str] | None = None,
    listen: list[str] | None = None,
    config_file: str | None = None,
    extra: list[str] | None = None,
    multicast: bool = True,
    retry_connect: bool = False,
) -> zenoh.Config:
    """Build a zenoh.Config; a client with no --connect goes to the local router."""
    conf = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    defaults = zenoh.Config()
    for key, value in TX_QUEUE.items():
        if conf.get_json(key) == defaults.get_json(key):  # a config file's own value wins
            conf.insert_json5(key, value)
    if connect is None and mode == "client" and not config_file:
        connect = [DEFAULT_ROUTER]
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
        if retry_connect:
            # Services wait for their router instead of failing at open.
            conf.insert_json5("connect/timeout_ms", "-1")
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    if not multicast:
        conf.insert_json5("scouting/multicast/enabled", "false")
    for item in extra or []:
        key, sep, value = item.partition(":")
        if not sep:
            raise ValueError(f"--cfg expects KEY:VALUE, got {item!r}")
        conf.insert_json5(key, value)
    return conf
