"""The planner service (``twr-planner``): goals in, wheel references out (docs/WIRE.md).

Modules: ``settings`` (the instance's settings and command line), ``clock`` (a robot's sim
clock from its states), ``lead`` (how far ahead a new plan starts), ``planning`` (one goal's
plan or replan), ``streaming`` (a plan as wheels/ref windows), ``documents`` (the trajectory
documents, in worker processes), ``errors`` (what is sent back) and ``service`` (the Zenoh
service and ``main``).
"""

from .service import main
from .settings import build_parser

__all__ = ["build_parser", "main"]
