"""The navigator service (``twr-navigator``): destinations to way-points on a map it builds.

Modules: ``mapping`` (the log-odds grid from scans), ``routing`` (cost grid, route, way-points),
``core`` (the decisions, pure), ``settings`` (command line), ``service`` (Zenoh glue, ``main``).
docs/NAVIGATOR.md.
"""

from .service import main
from .settings import build_parser

__all__ = ["build_parser", "main"]
