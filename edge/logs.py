"""Structured logging for the daemon: one JSON object per line on stderr (journald keeps each line whole).

    {"ts": "2026-05-01T10:00:00.123Z", "level": "info", "logger": "edge.daemon", "msg": "...", <extra>}

Extra fields come from ``logging``'s ``extra=``: ``LOG.info("target sent", extra={"target_id": 7})``.
Values JSON cannot hold (numpy scalars, paths) are converted (``.item()`` or ``str``). An
exception adds ``exc`` (the formatted traceback). ``json=False`` gives a line a person reads
at a terminal, with the extras as ``key=value``.
"""

from __future__ import annotations

import datetime as dt
import json as _json
import logging
import math
import sys
import time
from typing import IO, Any

# Attributes every LogRecord has; anything else on a record came from ``extra=``.
_STANDARD = frozenset(logging.LogRecord("", 0, "", 0, "", None, None).__dict__) | {
    "message",
    "asctime",
    "taskName",
}
_HANDLER_NAME = "nutsedge-logs"


def _plain(value: Any) -> Any:
    item = getattr(value, "item", None)
    if callable(item):
        try:
            return item()
        except (TypeError, ValueError):
            pass
    return str(value)


def record_extras(record: logging.LogRecord) -> dict[str, Any]:
    return {k: v for k, v in record.__dict__.items() if k not in _STANDARD and not k.startswith("_")}


def _timestamp(record: logging.LogRecord) -> str:
    t = dt.datetime.fromtimestamp(record.created, tz=dt.UTC)
    return t.isoformat(timespec="milliseconds").replace("+00:00", "Z")


class JsonFormatter(logging.Formatter):
    """A LogRecord -> one JSON line: ts (UTC), level, logger, msg, then the extras."""

    def format(self, record: logging.LogRecord) -> str:
        obj: dict[str, Any] = {
            "ts": _timestamp(record),
            "level": record.levelname.lower(),
            "logger": record.name,
            "msg": record.getMessage(),
        }
        for key, value in record_extras(record).items():
            obj.setdefault(key, value)
        if record.exc_info:
            obj["exc"] = self.formatException(record.exc_info)
        if record.stack_info:
            obj["stack"] = self.formatStack(record.stack_info)
        return _json.dumps(obj, default=_plain, ensure_ascii=False)


class HumanFormatter(logging.Formatter):
    """``2026-05-01T10:00:00.123Z INFO edge.daemon: msg key=value``."""

    def format(self, record: logging.LogRecord) -> str:
        extras = " ".join(
            f"{k}={_plain(v) if not isinstance(v, str | int | float) else v}"
            for k, v in record_extras(record).items()
        )
        line = f"{_timestamp(record)} {record.levelname} {record.name}: {record.getMessage()}"
        if extras:
            line += f" {extras}"
        if record.exc_info:
            line += "\n" + self.formatException(record.exc_info)
        return line


def setup_logging(
    level: str | int = "info",
    *,
    json: bool = True,
    json_lines: bool | None = None,
    stream: IO[str] | None = None,
) -> logging.Handler:
    """Configure the root logger with one stderr handler (replacing one an earlier call installed).

    ``level``: a name ("debug", "info", "warning", "error") or a logging constant.
    ``json_lines``: the same as ``json`` (the config's name, ``run.log_json``); it wins when given.
    Returns the handler.
    """
    if json_lines is not None:
        json = json_lines
    if isinstance(level, str):
        numeric = logging.getLevelName(level.upper())
        if not isinstance(numeric, int):
            raise ValueError(f"log level: expected debug, info, warning, error or critical, got {level!r}")
        level = numeric
    root = logging.getLogger()
    for h in list(root.handlers):
        if h.get_name() == _HANDLER_NAME:
            root.removeHandler(h)
    handler = logging.StreamHandler(sys.stderr if stream is None else stream)
    handler.set_name(_HANDLER_NAME)
    handler.setFormatter(JsonFormatter() if json else HumanFormatter())
    root.addHandler(handler)
    root.setLevel(level)
    logging.captureWarnings(True)
    return handler


class RateLimitedLog:
    """At most one line per ``key`` every ``interval_s`` (monotonic); the next line that gets
    through says how many were held back (``suppressed`` in its extras). For events that can
    repeat every frame (a broken model, rejected link frames): the first is always logged."""

    def __init__(self, logger: logging.Logger, *, interval_s: float = 10.0) -> None:
        if not interval_s > 0:
            raise ValueError(f"interval_s: must be > 0, got {interval_s}")
        self.logger = logger
        self.interval_s = interval_s
        self._next: dict[str, float] = {}
        self._held: dict[str, int] = {}

    def log(self, level: int, key: str, msg: str, *args: Any, extra: dict[str, Any] | None = None) -> bool:
        """Log unless ``key`` logged within ``interval_s``; True when the line was written."""
        now = time.monotonic()
        if now < self._next.get(key, -math.inf):
            self._held[key] = self._held.get(key, 0) + 1
            return False
        self._next[key] = now + self.interval_s
        held = self._held.pop(key, 0)
        self.logger.log(level, msg, *args, extra={**(extra or {}), "suppressed": held})
        return True
