"""Reports of bad input, at a bounded rate.

Every refused sample is counted; an ``error`` event (and a log line) goes out for it unless
its topic already had ``rate`` of them in the last second: a robot that publishes garbage at
20 Hz, or a fuzzer, must not flood the events and the log.  The samples left unreported
are counted in the ``suppressed`` field (and by code in ``suppressed_codes``) of the
topic's next ``error`` event, or of an ``errors_suppressed`` event once a second
(:meth:`Reporter.flush`), so that every bad sample is accounted for on the wire.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from twr.services.wire import error_body

WINDOW = 1.0  # [s] of the rate limit and of the summaries


@dataclass
class _Topic:
    sent: list[float] = field(default_factory=list)  # wall times of recent events
    suppressed: Counter[str] = field(default_factory=Counter)  # by code
    since: float = 0.0  # wall time of the first suppressed report

    def take(self) -> dict[str, Any]:
        out = {"suppressed": sum(self.suppressed.values()),
               "suppressed_codes": dict(self.suppressed)}
        self.suppressed = Counter()
        return out


class Reporter:
    """Error events of one robot's inputs."""

    def __init__(self, rate: float) -> None:
        self.rate = rate
        self.counts: dict[tuple[str, str], int] = {}  # (topic, code) -> refused samples
        self._topics: dict[str, _Topic] = {}

    def report(self, topic: str, code: str, message: str, field: str | None, wall: float
               ) -> dict[str, Any] | None:
        """The body of the ``error`` event for a refused sample, None when rate-limited."""
        key = (topic, code)
        self.counts[key] = self.counts.get(key, 0) + 1
        st = self._topics.setdefault(topic, _Topic())
        st.sent = [w for w in st.sent if wall - w < WINDOW]
        if len(st.sent) >= self.rate:
            if not st.suppressed:
                st.since = wall
            st.suppressed[code] += 1
            return None
        st.sent.append(wall)
        body: dict[str, Any] = {"type": "error", "topic": topic,
                                **error_body(code, message, field)}
        if st.suppressed:
            body.update(st.take())
        return body

    def flush(self, wall: float) -> list[dict[str, Any]]:
        """``errors_suppressed`` events for the topics whose refused samples waited for a
        report for ``WINDOW``."""
        out = []
        for topic, st in self._topics.items():
            if st.suppressed and wall - st.since >= WINDOW:
                out.append({"type": "errors_suppressed", "topic": topic, **st.take()})
        return out
