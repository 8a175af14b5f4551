"""The planner service (``twr-planner``): goals in, wheel references out (docs/WIRE.md)."""

from .service import build_parser, main

__all__ = ["build_parser", "main"]
