"""PyBullet simulator of differential-drive robots, driven over Zenoh (twr.simulator)."""

from .service import build_parser, main

__all__ = ["build_parser", "main"]
