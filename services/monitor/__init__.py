"""The monitor service (``twr-monitor``): per-plan metrics from the wire, stored in SQLite."""

from .service import build_parser, main

__all__ = ["build_parser", "main"]
