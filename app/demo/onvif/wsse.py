"""WS-Security UsernameToken checks as an ONVIF device makes them (UsernameToken Profile
1.0: PasswordDigest = Base64(SHA-1(nonce + created + password)), or PasswordText), with a
replay window on `Created` and a cache of nonces seen inside it."""

from __future__ import annotations

import base64
import binascii
import hashlib
import hmac
import threading
import time
import xml.etree.ElementTree as ET
from datetime import UTC, datetime

WSSE = "http://docs.oasis-open.org/wss/2004/01/oasis-200401-wss-wssecurity-secext-1.0.xsd"
WSU = "http://docs.oasis-open.org/wss/2004/01/oasis-200401-wss-wssecurity-utility-1.0.xsd"
DIGEST = "#PasswordDigest"
TEXT = "#PasswordText"
WINDOW_S = 300.0  # a Created further than this from the device's clock is refused


def password_digest(nonce: bytes, created: str, password: str) -> str:
    """Base64(SHA-1(nonce + created + password)), as the profile defines it."""
    raw = hashlib.sha1(nonce + created.encode() + password.encode(), usedforsecurity=False)
    return base64.b64encode(raw.digest()).decode("ascii")


class NonceCache:
    """Nonces seen within the replay window (a second use is a replay)."""

    def __init__(self, window_s: float = WINDOW_S) -> None:
        self.window_s = window_s
        self._seen: dict[bytes, float] = {}
        self._lock = threading.Lock()

    def fresh(self, nonce: bytes) -> bool:
        """True the first time a nonce is seen within the window."""
        now = time.monotonic()
        with self._lock:
            if len(self._seen) > 4096:
                self._seen = {n: t for n, t in self._seen.items() if t >= now}
            if self._seen.get(nonce, -1.0) >= now:
                return False
            self._seen[nonce] = now + 2 * self.window_s
            return True


def _created(text: str) -> datetime:
    t = datetime.fromisoformat(text.strip())
    return t if t.tzinfo else t.replace(tzinfo=UTC)


def check_token(
    header: ET.Element | None,
    username: str,
    password: str,
    now: datetime,
    nonces: NonceCache,
) -> str | None:
    """Why the request's UsernameToken is not good enough (None: it is)."""
    token = None if header is None else header.find(f"{{{WSSE}}}Security/{{{WSSE}}}UsernameToken")
    if token is None:
        return "no WS-Security UsernameToken"
    user = (token.findtext(f"{{{WSSE}}}Username") or "").strip()
    pw_el = token.find(f"{{{WSSE}}}Password")
    if pw_el is None:
        return "no password"
    given = (pw_el.text or "").strip()
    kind = pw_el.get("Type", TEXT)
    created = token.findtext(f"{{{WSU}}}Created")
    if created is not None:
        try:
            skew = abs((_created(created) - now).total_seconds())
        except ValueError:
            return "unreadable Created"
        if skew > WINDOW_S:
            return f"Created is {skew:.0f} s off the device clock"
    if kind.endswith(DIGEST):
        nonce_text = token.findtext(f"{{{WSSE}}}Nonce")
        if nonce_text is None or created is None:
            return "a digest needs a Nonce and a Created"
        try:
            nonce = base64.b64decode(nonce_text.strip(), validate=True)
        except (binascii.Error, ValueError):
            return "unreadable Nonce"
        expected = password_digest(nonce, created.strip(), password)
        ok = hmac.compare_digest(user.encode(), username.encode()) & hmac.compare_digest(
            given.encode(), expected.encode()
        )
        if not ok:
            return "wrong user name or password"
        if not nonces.fresh(nonce):
            return "nonce already used"
        return None
    if kind.endswith(TEXT):
        ok = hmac.compare_digest(user.encode(), username.encode()) & hmac.compare_digest(
            given.encode(), password.encode()
        )
        return None if ok else "wrong user name or password"
    return f"unknown password type {kind}"
