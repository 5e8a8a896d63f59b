"""Password sign-in limits, counted atomically in the database across threads and processes.

Every attempt is counted as a failure *before* its password is checked, under a row lock on
its counters, so N parallel guesses can never get more than the limit checked. Counters:

- the (user, address) pair: `max_failures` free failures per window, then each further
  attempt waits `delay_s`, doubling per failure (capped at the window). A guesser at one
  address thus cannot lock the user out elsewhere.
- the user, from every address: a higher ceiling against guessing from many addresses.
- the address, over every username: a ceiling against one address spraying usernames.

A successful sign-in returns its reserved failure and gives the pair a fresh start.
"""

from __future__ import annotations

import ipaddress
import math
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import case, delete, select, update
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Session

from app.config import Settings
from app.db.base import utcnow
from app.db.models import LoginLimit
from app.errors import RateLimitedError


@dataclass(frozen=True)
class LoginPolicy:
    """How many failed sign-ins are allowed, and how the delay grows past them."""

    max_failures: int
    window_s: float
    delay_s: float
    user_max_failures: int
    ip_max_failures: int

    @classmethod
    def from_settings(cls, s: Settings) -> LoginPolicy:
        """The policy of these settings."""
        return cls(
            s.login_max_failures,
            s.login_window_s,
            s.login_delay_s,
            s.login_user_max_failures,
            s.login_ip_max_failures,
        )

    def delay_after(self, failures: int) -> float:
        """Seconds the pair waits after its `failures`-th failure in the window."""
        if failures < self.max_failures:
            return 0.0
        return min(self.delay_s * 2.0 ** (failures - self.max_failures), self.window_s)


def network_of(ip: str) -> str:
    """The address a limit counts: IPv4 itself, IPv6 by its /64 (one host holds a /64)."""
    try:
        addr = ipaddress.ip_address(ip)
    except ValueError:
        return ip[:64]
    if isinstance(addr, ipaddress.IPv6Address):
        if addr.ipv4_mapped is not None:
            return str(addr.ipv4_mapped)
        return str(ipaddress.ip_network(f"{addr}/64", strict=False))
    return str(addr)


def _keys(username: str, ip: str) -> tuple[str, str, str]:
    """The (pair, user, address) counter keys."""
    net = network_of(ip)
    return f"p:{net} {username[:64]}", f"u:{username[:64]}", f"a:{net}"


def _lock_counters(session: Session, keys: list[str], now: datetime) -> dict[str, Any]:
    """Create absent counters and lock all of them in one upsert; their current values.

    On PostgreSQL ON CONFLICT DO UPDATE locks each row (in the order given) with no gap in
    which another process could delete it; on SQLite the write takes the database lock.
    """
    values = [{"key": k, "failures": 0, "window_start": now, "next_at": now} for k in keys]
    dialect = session.get_bind().dialect.name
    if dialect == "postgresql":
        stmt: Any = postgresql.insert(LoginLimit).values(values)
    elif dialect == "sqlite":
        stmt = sqlite.insert(LoginLimit).values(values)
    else:  # pragma: no cover - only SQLite and PostgreSQL are supported
        raise RuntimeError(f"login limits need SQLite or PostgreSQL, not {dialect}")
    stmt = stmt.on_conflict_do_update(
        index_elements=["key"], set_={"failures": LoginLimit.failures}
    ).returning(LoginLimit.key, LoginLimit.failures, LoginLimit.window_start, LoginLimit.next_at)
    return {r.key: r._asdict() for r in session.execute(stmt)}


def reserve_login(
    session: Session,
    username: str,
    ip: str,
    policy: LoginPolicy,
    now: datetime | None = None,
) -> None:
    """Count an attempt as failed before its password is checked; commits at once.

    Raises RateLimitedError (429 with Retry-After) without counting when a limit is reached.
    Call it on a session with no transaction open.
    """
    pair_key, user_key, addr_key = _keys(username, ip)
    keys = sorted((pair_key, user_key, addr_key))  # one lock order for every caller
    rows = _lock_counters(session, keys, now or utcnow())
    now = now or utcnow()  # the time of the decision: after waiting for the locks
    window = timedelta(seconds=policy.window_s)
    for row in rows.values():
        if row["window_start"] + window <= now:
            row.update(failures=0, window_start=now, next_at=now)
    pair, user, addr = rows[pair_key], rows[user_key], rows[addr_key]
    until = now
    if pair["failures"] >= policy.max_failures:
        until = max(until, pair["next_at"])
    if user["failures"] >= policy.user_max_failures:
        until = max(until, user["window_start"] + window)
    if addr["failures"] >= policy.ip_max_failures:
        until = max(until, addr["window_start"] + window)
    if until > now:
        session.rollback()
        wait = max(1, math.ceil((until - now).total_seconds()))
        raise RateLimitedError("too many failed sign-ins; try again later", wait)
    for row in rows.values():
        row["failures"] += 1
    pair["next_at"] = now + timedelta(seconds=policy.delay_after(pair["failures"]))
    session.execute(update(LoginLimit), [rows[k] for k in keys])  # by primary key
    session.commit()


def release_login(session: Session, username: str, ip: str) -> None:
    """A successful sign-in: return its reserved failure; the pair starts afresh."""
    pair_key, user_key, addr_key = _keys(username, ip)
    back = case((LoginLimit.failures > 0, LoginLimit.failures - 1), else_=0)
    for key in sorted((pair_key, user_key, addr_key)):  # the lock order of reserve_login
        if key == pair_key:
            session.execute(delete(LoginLimit).where(LoginLimit.key == key))
        else:
            session.execute(update(LoginLimit).where(LoginLimit.key == key).values(failures=back))


def prune_login_limits(session: Session, policy: LoginPolicy, batch: int = 1000) -> None:
    """Forget counters whose window and delay have both run out (skipping locked ones)."""
    now = utcnow()
    stale = (
        select(LoginLimit.key)
        .where(LoginLimit.window_start < now - timedelta(seconds=policy.window_s))
        .where(LoginLimit.next_at < now)
        .limit(batch)
        .with_for_update(skip_locked=True)
    )
    session.execute(delete(LoginLimit).where(LoginLimit.key.in_(stale)))
