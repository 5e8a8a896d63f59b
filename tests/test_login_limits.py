"""Sign-in limits on real servers: counted atomically per (user, address), a progressive
delay, a per-user ceiling, and X-Forwarded-For trusted only from configured proxies."""

from __future__ import annotations

import threading
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from datetime import timedelta
from pathlib import Path

import httpx
import pytest
from sqlalchemy import create_engine, func, select

from app.db.base import utcnow
from app.db.engine import make_engine, make_session_factory
from app.db.models import LoginAttempt, LoginLimit
from app.errors import RateLimitedError
from app.services.login_limits import (
    LoginPolicy,
    prune_login_limits,
    release_login,
    reserve_login,
)
from tests.conftest import ADMIN
from tests.servers import running_server, server_env

PASSWORD = "the supervisor's password"


def _add_user(base: str, name: str) -> None:
    """Create a supervisor with PASSWORD."""
    body = {"username": name, "role": "supervisor", "password": PASSWORD}
    r = httpx.post(f"{base}/api/v1/users", headers=ADMIN, json=body, timeout=30)
    assert r.status_code == 201, r.text


def _login(
    base: str, user: str, password: str, source: str = "127.0.0.1", **headers: str
) -> httpx.Response:
    """Sign in from the loopback address `source` (any of 127.0.0.0/8 on Linux)."""
    transport = httpx.HTTPTransport(local_address=source)
    with httpx.Client(base_url=base, transport=transport, timeout=120) as c:
        return c.post(
            "/api/v1/auth/login", json={"username": user, "password": password}, headers=headers
        )


def _attempts(db_url: str, user: str) -> list[tuple[str, bool]]:
    """(address, success) of every password check recorded for `user`."""
    eng = create_engine(db_url)
    with eng.connect() as c:
        rows = c.execute(
            select(LoginAttempt.client_ip, LoginAttempt.success).where(
                LoginAttempt.username == user
            )
        ).all()
    eng.dispose()
    return [(r[0], r[1]) for r in rows]


def test_parallel_wrong_passwords_check_at_most_the_limit(db_url: str, tmp_path: Path) -> None:
    """40 wrong passwords at once for one user from one address: 5 checked, 35 refused."""
    env = server_env(
        db_url, tmp_path, PITWATCH_LOGIN_MAX_FAILURES="5", PITWATCH_LOGIN_DELAY_S="300"
    )
    with running_server(env) as base:
        _add_user(base, "sup")
        start = threading.Barrier(40)

        def guess(i: int) -> httpx.Response:
            start.wait(timeout=60)
            return _login(base, "sup", f"wrong guess {i}")

        with ThreadPoolExecutor(40) as ex:
            answers = list(ex.map(guess, range(40)))
    codes = Counter(r.status_code for r in answers)
    assert codes == {401: 5, 429: 35}, codes
    assert len(_attempts(db_url, "sup")) == 5  # password verifications, not just answers
    waits = [int(r.headers["retry-after"]) for r in answers if r.status_code == 429]
    assert all(1 <= w <= 300 for w in waits), waits


def test_attacker_elsewhere_cannot_lock_the_user_out(db_url: str, tmp_path: Path) -> None:
    """Address A exhausts its limit for the supervisor; the supervisor at B still signs in."""
    env = server_env(
        db_url, tmp_path, PITWATCH_LOGIN_MAX_FAILURES="5", PITWATCH_LOGIN_DELAY_S="300"
    )
    with running_server(env) as base:
        _add_user(base, "sup")
        for i in range(5):
            assert _login(base, "sup", f"guess {i}", source="127.0.0.2").status_code == 401
        refused = _login(base, "sup", "guess 5", source="127.0.0.2")
        assert refused.status_code == 429
        assert 200 <= int(refused.headers["retry-after"]) <= 300
        # the pair stays limited even with the right password: no guess gets checked
        assert _login(base, "sup", PASSWORD, source="127.0.0.2").status_code == 429
        ok = _login(base, "sup", PASSWORD, source="127.0.0.3")
        assert ok.status_code == 200, ok.text
        assert ok.json()["name"] == "sup"
    assert Counter(_attempts(db_url, "sup")) == {("127.0.0.2", False): 5, ("127.0.0.3", True): 1}


def _policy(**kw: float) -> LoginPolicy:
    """A small policy for service-level tests."""
    base = {"max_failures": 2, "window_s": 600, "delay_s": 60, "user_max_failures": 7}
    return LoginPolicy(**{**base, "ip_max_failures": 100, **kw})  # type: ignore[arg-type]


def _retry_after(factory: object, user: str, ip: str, policy: LoginPolicy, at: object) -> int:
    """0 when an attempt is let through (and counted), else the Retry-After of the refusal."""
    with factory() as s:  # type: ignore[operator]
        try:
            reserve_login(s, user, ip, policy, now=at)
        except RateLimitedError as exc:
            return exc.retry_after_s
    return 0


def test_delay_doubles_past_the_limit_and_the_window_resets(db_url: str) -> None:
    engine = make_engine(db_url)
    factory = make_session_factory(engine)
    p, t = _policy(), utcnow()
    assert [_retry_after(factory, "u", "10.0.0.1", p, t) for _ in range(3)] == [0, 0, 60]
    assert _retry_after(factory, "u", "10.0.0.1", p, t + timedelta(seconds=59)) == 1
    assert _retry_after(factory, "u", "10.0.0.1", p, t + timedelta(seconds=60)) == 0
    assert _retry_after(factory, "u", "10.0.0.1", p, t + timedelta(seconds=60)) == 120
    assert _retry_after(factory, "u", "10.0.0.1", p, t + timedelta(seconds=180)) == 0
    assert _retry_after(factory, "u", "10.0.0.1", p, t + timedelta(seconds=180)) == 240
    # other users at this address and this user elsewhere are unaffected
    assert _retry_after(factory, "v", "10.0.0.1", p, t + timedelta(seconds=180)) == 0
    assert _retry_after(factory, "u", "10.0.0.2", p, t + timedelta(seconds=180)) == 0
    # a success gives the pair a fresh start
    with factory() as s:
        release_login(s, "u", "10.0.0.2")
        s.commit()
    # the window (600 s from the first failure) ends: the pair starts over
    later = t + timedelta(seconds=601)
    assert [_retry_after(factory, "u", "10.0.0.1", p, later) for _ in range(3)] == [0, 0, 60]
    engine.dispose()


def test_per_user_ceiling_across_addresses(db_url: str) -> None:
    """Many addresses together hit the user's ceiling (7 here); then every address waits."""
    engine = make_engine(db_url)
    factory = make_session_factory(engine)
    p, t = _policy(), utcnow()
    got = [_retry_after(factory, "u", f"10.0.1.{i // 2}", p, t) for i in range(7)]
    assert got == [0] * 7
    wait = _retry_after(factory, "u", "10.0.2.1", p, t + timedelta(seconds=100))
    assert wait == 500  # until the user's window ends
    assert _retry_after(factory, "other", "10.0.2.1", p, t) == 0
    engine.dispose()


def test_per_address_ceiling_across_usernames(db_url: str) -> None:
    engine = make_engine(db_url)
    factory = make_session_factory(engine)
    p, t = _policy(ip_max_failures=4), utcnow()
    assert [_retry_after(factory, f"u{i}", "10.0.3.1", p, t) for i in range(4)] == [0] * 4
    assert _retry_after(factory, "u9", "10.0.3.1", p, t) == 600
    assert _retry_after(factory, "u9", "10.0.3.2", p, t) == 0
    engine.dispose()


def _limited_addresses(db_url: str, tmp_path: Path, **env: str) -> tuple[list[int], list[str]]:
    """Six wrong sign-ins from loopback, each with its own X-Forwarded-For; (codes, addresses)."""
    settings = {"PITWATCH_LOGIN_MAX_FAILURES": "3", "PITWATCH_LOGIN_DELAY_S": "300", **env}
    with running_server(server_env(db_url, tmp_path, **settings)) as base:
        _add_user(base, "sup")
        codes = [
            _login(base, "sup", "wrong", **{"X-Forwarded-For": f"203.0.113.{i}"}).status_code
            for i in range(1, 7)
        ]
    return codes, [ip for ip, _ in _attempts(db_url, "sup")]


@pytest.fixture
def sqlite_url(tmp_path: Path) -> str:
    """A SQLite file for a server to migrate."""
    return f"sqlite:///{tmp_path / 'xff.db'}"


def test_forwarded_for_is_ignored_unless_the_proxy_is_trusted(
    sqlite_url: str, tmp_path: Path
) -> None:
    codes, seen = _limited_addresses(sqlite_url, tmp_path / "a")
    assert seen == ["127.0.0.1"] * 3  # the limiter keys on the peer, not on the header
    assert codes == [401, 401, 401, 429, 429, 429]


def test_forwarded_for_from_a_trusted_proxy(sqlite_url: str, tmp_path: Path) -> None:
    codes, seen = _limited_addresses(
        sqlite_url, tmp_path / "b", PITWATCH_TRUSTED_PROXIES="10.9.0.0/16, 127.0.0.1"
    )
    assert seen == [f"203.0.113.{i}" for i in range(1, 7)]
    assert codes == [401] * 6


def test_bad_trusted_proxies_setting_is_a_clear_error(tmp_path: Path) -> None:
    import subprocess
    import sys

    from tests.conftest import ROOT

    env = server_env(f"sqlite:///{tmp_path / 'x.db'}", tmp_path, PITWATCH_TRUSTED_PROXIES="nope")
    r = subprocess.run(
        [sys.executable, "-m", "app.cli", "serve"],
        env=env,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert "PITWATCH_TRUSTED_PROXIES" in r.stderr and "Traceback" not in r.stderr


def test_checked_attempts_count_matches_in_process(db_url: str, tmp_path: Path) -> None:
    """The in-process app counts a refused attempt nowhere: only checked ones are recorded."""
    from fastapi.testclient import TestClient

    from app.main import create_app
    from tests.conftest import make_settings

    app = create_app(make_settings(db_url, tmp_path, login_max_failures=2, login_delay_s=300))
    with TestClient(app) as c:
        c.post(
            "/api/v1/users",
            headers=ADMIN,
            json={"username": "eve", "role": "viewer", "password": PASSWORD},
        )
        codes = [
            c.post("/api/v1/auth/login", json={"username": "eve", "password": "x" * 9}).status_code
            for _ in range(4)
        ]
    assert codes == [401, 401, 429, 429]
    engine = make_engine(db_url)
    with engine.connect() as conn:
        n = conn.scalar(select(func.count()).select_from(LoginAttempt))
    engine.dispose()
    assert n == 2


def test_prune_forgets_only_finished_counters(db_url: str) -> None:
    engine = make_engine(db_url)
    factory = make_session_factory(engine)
    p, t = _policy(window_s=60, delay_s=1000), utcnow()
    old = t - timedelta(seconds=3600)
    for ip in ("10.0.4.1", "10.0.4.1", "10.0.4.2"):
        assert _retry_after(factory, "u", ip, p, old) == 0  # an hour ago: all finished
    assert _retry_after(factory, "w", "10.0.4.9", p, t) == 0
    with factory() as s:
        prune_login_limits(s, p)
        s.commit()
        left = set(s.scalars(select(LoginLimit.key)))
    assert left == {"p:10.0.4.9 w", "u:w", "a:10.0.4.9"}
    engine.dispose()


def test_ipv6_is_counted_by_its_64() -> None:
    """One host holds a /64: its addresses share one counter; IPv4 (also mapped) is itself."""
    from app.services.login_limits import network_of

    assert (
        network_of("2001:db8:1:2::1") == network_of("2001:db8:1:2:ffff::9") == ("2001:db8:1:2::/64")
    )
    assert network_of("2001:db8:1:3::1") != network_of("2001:db8:1:2::1")
    assert network_of("192.0.2.7") == network_of("::ffff:192.0.2.7") == "192.0.2.7"
