"""Keep API keys sent as `?key=` (PITWATCH_QUERY_KEYS) and unsubscribe tokens out of
PitWatch's own logs."""

from __future__ import annotations

import logging
import re
from urllib.parse import unquote_plus

_PARAM = re.compile(r"([?&])([^=&\s\"'?]*)=([^&\s\"']*)")
SECRET_NAMES = frozenset({"key", "api_key", "token"})
LOGGERS = ("uvicorn.access", "uvicorn.error", "pitwatch")


def _name(raw: str) -> str:
    """A query parameter's name as a server reads it (percent-decoded, `%256b` twice)."""
    for _ in range(3):
        decoded = unquote_plus(raw)
        if decoded == raw:
            break
        raw = decoded
    return raw.strip().lower()


def _hide(m: re.Match[str]) -> str:
    """One name=value pair, its value *** when the name is a secret's."""
    return f"{m[1]}{m[2]}=***" if _name(m[2]) in SECRET_NAMES else m[0]


def redact(text: str) -> str:
    """`text` with the value of every key= / api_key= / token= parameter (however its name
    is percent-encoded) replaced by ***."""
    return _PARAM.sub(_hide, text)


class QueryKeyRedactor(logging.Filter):
    """Rewrites a record's message and arguments so no `key=` value is logged."""

    def filter(self, record: logging.LogRecord) -> bool:
        """Redact, and always let the record through."""
        if isinstance(record.msg, str):
            record.msg = redact(record.msg)
        if isinstance(record.args, tuple):
            record.args = tuple(redact(a) if isinstance(a, str) else a for a in record.args)
        return True


def install() -> None:
    """Add the filter to uvicorn's access and error loggers (once per process)."""
    for name in LOGGERS:
        logger = logging.getLogger(name)
        if not any(isinstance(f, QueryKeyRedactor) for f in logger.filters):
            logger.addFilter(QueryKeyRedactor())
