"""The monitor service (``twr-monitor``): per-plan metrics from the wire, stored in SQLite.

Modules: ``metrics`` (a plan's measured metrics, pure), ``core`` (the plans and robots from
the messages, and the query answers; no Zenoh), ``store`` (the SQLite file) and ``service``
(the Zenoh service and ``main``).
"""

from .service import build_parser, main

__all__ = ["build_parser", "main"]
