"""Logging setup of ``rehab serve``: uvicorn's configuration plus a filter that hides tokens.

A non-browser telemetry client may pass its bearer token as ``?token=``; the
access log would otherwise record it. :class:`RedactTokens` replaces every
``token=...`` in a log line by ``token=***``.
"""

from __future__ import annotations

import copy
import logging
import re
from typing import Any

_TOKEN = re.compile(r"(token=)[^&\s\"']+")


class RedactTokens(logging.Filter):
    """Rewrite log records so that no ``token=`` value reaches a handler."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.args, tuple) and record.args:
            record.args = tuple(_TOKEN.sub(r"\1***", a) if isinstance(a, str) else a for a in record.args)
        elif isinstance(record.args, dict):
            record.args = {k: _TOKEN.sub(r"\1***", v) if isinstance(v, str) else v for k, v in record.args.items()}
        if isinstance(record.msg, str) and "token=" in record.msg:
            record.msg = _TOKEN.sub(r"\1***", record.msg)
        return True


def uvicorn_log_config() -> dict[str, Any]:
    """uvicorn's default logging configuration with :class:`RedactTokens` on every handler."""
    from uvicorn.config import LOGGING_CONFIG

    cfg = copy.deepcopy(LOGGING_CONFIG)
    cfg.setdefault("filters", {})["redact_tokens"] = {"()": "app.logs.RedactTokens"}
    for h in cfg.get("handlers", {}).values():
        h.setdefault("filters", []).append("redact_tokens")
    return cfg
