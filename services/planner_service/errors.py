"""The errors the planner service sends back: a reply_err for a get, an event for a put."""

from __future__ import annotations

import dataclasses
import sys
from dataclasses import dataclass
from typing import Any

from twr.services.wire import JSON, error_body


@dataclass
class RequestError(Exception):
    """An error to send back: ``error_body(code, message, field)``, as an ``event_type``
    event (``error`` or ``plan_rejected``) in the request's ``encoding``."""

    code: str
    message: str
    field: str | None = None
    event_type: str = "error"
    encoding: str = JSON
    details: dict[str, Any] = dataclasses.field(default_factory=dict)  # more keys of the error body

    def body(self) -> dict[str, Any]:
        return error_body(self.code, self.message, self.field, self.details)


def current_error() -> str:
    """One line describing the exception being handled."""
    exc = sys.exc_info()[1]
    return f"{type(exc).__name__}: {exc}" if exc is not None else "unknown"
