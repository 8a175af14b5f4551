"""Key expressions of the wire (docs/WIRE.md); ``prefix`` defaults to ``twr``::

    {prefix}/{robot}/waypoints        put  -> planner      a goal
    {prefix}/{robot}/goal             put  -> navigator    a destination to navigate to
    {prefix}/{robot}/plan             get  -> planner      plan (dry run with "execute": false)
    {prefix}/{robot}/stop             put  -> planner      stop along the path in minimum time
    {prefix}/{robot}/map              put  -> planner      the occupancy grid plans keep clear of
    {prefix}/{robot}/wheels/ref       planner -> simulator wheel references with preview window
    {prefix}/{robot}/state            simulator ->         measured state, 60 Hz
    {prefix}/{robot}/scan             simulator, bridge -> laser scans with the pose at them
    {prefix}/{robot}/trajectory       planner ->           the accepted plan (trajectory schema)
    {prefix}/{robot}/navigator/map    navigator ->         the navigator's map (optional)
    {prefix}/{robot}/events           all ->               accepted/rejected/reached/watchdog...
    {prefix}/{robot}/metrics          monitor queryable    summary; .../metrics/plans[/<id>]
    {prefix}/{robot}/alive/{service}  liveliness tokens
"""

from __future__ import annotations

from dataclasses import dataclass

DEFAULT_PREFIX = "twr"
WILDCARD_CHARS = ("*", "$")  # a key chunk holding one of these is not one robot


@dataclass(frozen=True)
class Keys:
    """Key expressions of one robot (or of all robots with ``robot='*'``)."""

    robot: str
    prefix: str = DEFAULT_PREFIX

    def _k(self, suffix: str) -> str:
        return f"{self.prefix}/{self.robot}/{suffix}"

    @property
    def waypoints(self) -> str:
        return self._k("waypoints")

    @property
    def goal(self) -> str:
        """A destination for the navigator (services/navigator), docs/WIRE.md."""
        return self._k("goal")

    @property
    def plan(self) -> str:
        return self._k("plan")

    @property
    def stop(self) -> str:
        return self._k("stop")

    @property
    def map(self) -> str:
        return self._k("map")

    @property
    def wheels_ref(self) -> str:
        return self._k("wheels/ref")

    @property
    def state(self) -> str:
        return self._k("state")

    @property
    def scan(self) -> str:
        return self._k("scan")

    @property
    def trajectory(self) -> str:
        return self._k("trajectory")

    @property
    def navigator_map(self) -> str:
        """The navigator's map of what it has seen (a map message, docs/WIRE.md)."""
        return self._k("navigator/map")

    @property
    def events(self) -> str:
        return self._k("events")

    @property
    def metrics(self) -> str:
        return self._k("metrics")

    def alive(self, service: str) -> str:
        return self._k(f"alive/{service}")


def robot_of(key: str, prefix: str = DEFAULT_PREFIX) -> str:
    """The robot chunk of a key ``prefix/robot/...`` (as it is: it may be a wildcard in a
    query's key; see :func:`is_one_robot`).  Raises ValueError for a key outside ``prefix``."""
    parts = str(key).split("/")
    if len(parts) < 3 or parts[0] != prefix or not parts[1]:
        raise ValueError(f"key {key!r} is not under prefix {prefix!r}")
    return parts[1]


def is_one_robot(chunk: str) -> bool:
    """Whether a robot chunk names one robot (no wildcard, one chunk)."""
    return bool(chunk) and "/" not in chunk and not any(c in chunk for c in WILDCARD_CHARS)
