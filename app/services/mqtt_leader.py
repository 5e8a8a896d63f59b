"""One MQTT publisher per database: on PostgreSQL the worker holds a session advisory lock
on a connection of its own; workers of other processes wait as standbys (their processes
still fan out into the outbox, so nothing is lost). SQLite is one host: no election."""

from __future__ import annotations

import logging
import zlib
from typing import Any

from sqlalchemy import Engine, text
from sqlalchemy.orm import Session, sessionmaker

log = logging.getLogger("pitwatch.mqtt")


class Leader:
    """The advisory lock of one topic prefix (held while `held` is True)."""

    def __init__(self, factory: sessionmaker[Session], prefix: str) -> None:
        bind = factory.kw.get("bind")
        self.engine: Engine | None = bind if isinstance(bind, Engine) else None
        self.key = zlib.crc32(f"pitwatch-mqtt:{prefix}".encode()) - 2**31
        self.conn: Any = None
        self.pg = self.engine is not None and self.engine.dialect.name == "postgresql"

    def acquire(self) -> bool:
        """Hold the lock (True), or another process publishes (False). Always True off PG."""
        if not self.pg:
            return True
        if self.conn is not None and self.check():
            return True
        self.release()
        assert self.engine is not None
        conn = self.engine.connect()
        try:
            got = bool(
                conn.execute(text("SELECT pg_try_advisory_lock(:k)"), {"k": self.key}).scalar()
            )
            conn.commit()
        except Exception:
            conn.close()
            raise
        if got:
            self.conn = conn
            log.info("MQTT: this process is the publisher (advisory lock %s)", self.key)
        else:
            conn.close()
        return got

    def check(self) -> bool:
        """Whether the lock's connection is still alive (a dropped connection lost it)."""
        if not self.pg:
            return True
        if self.conn is None:
            return False
        try:
            self.conn.execute(text("SELECT 1"))
            self.conn.commit()
            return True
        except Exception:
            log.warning("MQTT: the publisher lock's connection dropped", exc_info=True)
            self.release()
            return False

    def release(self) -> None:
        """Let go of the lock (closing its connection ends it)."""
        if self.conn is not None:
            try:
                self.conn.close()
            except Exception:
                log.debug("MQTT lock connection close failed", exc_info=True)
            self.conn = None
