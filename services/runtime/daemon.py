"""The process of a service: what every daemon's ``main`` does around its own work.

    with Daemon(log, args.log_level) as daemon:
        ...                                   # start-up that must precede any thread
        daemon.freeze()
        with daemon.open_session(conf) as session:
            ...                               # until daemon.stop is set

On entry: logging configured (``--log-level``, :func:`add_daemon_args`), SIGINT and SIGTERM
set the :attr:`Daemon.stop` event (the handlers in place before are restored on exit), and a
switch interval of 1 ms, so that Zenoh callbacks wait less for the GIL (ZENOH-NOTES).
:meth:`Daemon.open_session` opens the Zenoh session in a helper thread: a service waits for
its router for ever (``connect/timeout_ms`` -1), and a signal must still stop it; a stop
before the session is open raises :class:`StoppedError`, which the ``with`` block turns into
a clean exit.  :meth:`Daemon.freeze` takes the heap built so far out of the collector's reach.
"""

from __future__ import annotations

import argparse
import gc
import logging
import math
import signal
import sys
import threading
from types import FrameType
from typing import Any

import zenoh

LOG_FORMAT = "%(asctime)s %(name)s %(levelname)s %(message)s"
SWITCH_INTERVAL = 0.001  # [s] callbacks wait less for the GIL (ZENOH-NOTES)
SIGNALS = (signal.SIGINT, signal.SIGTERM)
OPEN_POLL = 0.05  # [s] a stop is seen this soon while the session opens


class StoppedError(Exception):
    """A stop signal came before the Zenoh session was open."""


def positive(text: str) -> float:
    """An argparse type: a finite number > 0."""
    value = float(text)
    if not math.isfinite(value) or value <= 0.0:
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


def non_negative(text: str) -> float:
    """An argparse type: a finite number >= 0."""
    value = float(text)
    if not math.isfinite(value) or value < 0.0:
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return value


def add_daemon_args(parser: argparse.ArgumentParser) -> None:
    """The options every daemon has besides the Zenoh ones (``--log-level``)."""
    parser.add_argument("--log-level", default="INFO", help="logging level (default INFO)")


def configure_logging(level: str) -> None:
    """One log format for every service; an unknown level name means INFO."""
    logging.basicConfig(level=getattr(logging, str(level).upper(), logging.INFO),
                        format=LOG_FORMAT)


class Daemon:
    """The signals, logging and Zenoh session of one service process (module docstring).

    ``log_level`` None leaves logging as it is (a program that prints its own lines)."""

    def __init__(self, log: logging.Logger, log_level: str | None = None) -> None:
        self.log = log
        self.log_level = log_level
        self.stop = threading.Event()
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> Daemon:
        if self.log_level is not None:
            configure_logging(self.log_level)
        self._previous = {sig: signal.signal(sig, self._on_signal) for sig in SIGNALS}
        sys.setswitchinterval(SWITCH_INTERVAL)
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *_exc: object) -> bool:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()
        if exc_type is not None and issubclass(exc_type, StoppedError):
            self.log.info("stopped before the Zenoh session was open")
            return True
        return False

    def _on_signal(self, signum: int, _frame: FrameType | None) -> None:
        self.log.info("signal %d: stopping", signum)
        self.stop.set()

    def open_session(self, conf: zenoh.Config) -> zenoh.Session:
        """``zenoh.open(conf)`` that a stop interrupts (:class:`StoppedError`); an error of the
        open is raised here, in the caller's thread."""
        box: dict[str, Any] = {}

        def opener() -> None:
            try:
                box["session"] = zenoh.open(conf)
            except BaseException as exc:  # raised in the caller's thread
                box["error"] = exc

        thread = threading.Thread(target=opener, name="zenoh-open", daemon=True)
        self.log.debug("opening the Zenoh session")
        thread.start()
        while thread.is_alive():
            if self.stop.wait(OPEN_POLL):
                raise StoppedError
        if "error" in box:
            raise box["error"]
        return box["session"]

    @staticmethod
    def freeze() -> None:
        """Move every object allocated so far (numpy, zenoh, the service's own long-lived
        state: most of the heap) out of the collector's reach: a full collection then scans
        only what the work allocates, instead of pausing every thread for tens of ms."""
        gc.freeze()
