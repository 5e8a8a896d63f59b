"""The SMTP side of e-mail: the settings, a checked connection (TLS never silently dropped,
no login in clear text), and what an SMTP refusal means for the outbox."""

from __future__ import annotations

import re
import smtplib
import ssl
from dataclasses import dataclass
from email.headerregistry import Address
from email.utils import parseaddr
from enum import Enum
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class SmtpConfig:
    """Where and how to send; the password never leaves this object except to login()."""

    host: str
    port: int = 587
    username: str | None = None
    password: str | None = None
    starttls: bool = True
    tls: bool = False
    sender: str = "PitWatch <pitwatch@localhost>"
    timeout_s: float = 30.0
    ca_file: Path | None = None
    allow_insecure_auth: bool = False

    def __repr__(self) -> str:
        """No password in logs or tracebacks."""
        return f"SmtpConfig(host={self.host!r}, port={self.port}, username={self.username!r})"


def config_of(settings: Any) -> SmtpConfig | None:
    """The SMTP settings, None when PITWATCH_SMTP_HOST is unset."""
    if not settings.smtp_host:
        return None
    pw = settings.smtp_password.get_secret_value() if settings.smtp_password else None
    return SmtpConfig(
        settings.smtp_host,
        settings.smtp_port,
        settings.smtp_username,
        pw,
        settings.smtp_starttls,
        settings.smtp_tls,
        settings.smtp_from,
        settings.smtp_timeout_s,
        settings.smtp_ca_file,
        bool(getattr(settings, "smtp_allow_insecure_auth", False)),
    )


class InsecureAuthError(smtplib.SMTPException):
    """A login was configured on a connection without TLS (the password would travel in
    clear text)."""


def connect(cfg: SmtpConfig) -> smtplib.SMTP:
    """An SMTP session: TLS (implicit or STARTTLS, never a silent fall-back to plain text)
    with the server's certificate checked, then AUTH when a username is set (refused
    without TLS unless `allow_insecure_auth`)."""
    if cfg.username and not (cfg.tls or cfg.starttls) and not cfg.allow_insecure_auth:
        raise InsecureAuthError(
            "PITWATCH_SMTP_USERNAME is set but neither STARTTLS nor TLS is on: refusing to send "
            "the password in clear text (set PITWATCH_SMTP_ALLOW_INSECURE_AUTH to allow it)"
        )
    ctx = ssl.create_default_context(cafile=str(cfg.ca_file) if cfg.ca_file else None)
    smtp: smtplib.SMTP
    if cfg.tls:
        smtp = smtplib.SMTP_SSL(cfg.host, cfg.port, timeout=cfg.timeout_s, context=ctx)
    else:
        smtp = smtplib.SMTP(cfg.host, cfg.port, timeout=cfg.timeout_s)
    try:
        smtp.ehlo()
        if cfg.starttls and not cfg.tls:
            smtp.starttls(context=ctx)  # SMTPNotSupportedError when the server offers none
            smtp.ehlo()
        if cfg.username:
            smtp.login(cfg.username, cfg.password or "")
    except BaseException:
        smtp.close()
        raise
    return smtp


def ascii_address(addr: str) -> str:
    """The address with its domain in punycode (an IDN domain needs no SMTPUTF8)."""
    name, spec = parseaddr(addr)
    if "@" not in spec or spec.isascii():
        return addr
    local, domain = spec.rsplit("@", 1)
    try:
        domain = domain.encode("idna").decode("ascii")
    except UnicodeError:
        return addr
    spec = f"{local}@{domain}"
    return str(Address(display_name=name, addr_spec=spec)) if name else spec


class Verdict(Enum):
    """What a failed send means."""

    DEAD = "dead"  # this message can never be delivered (to this recipient)
    RETRY = "retry"  # this message again, on the outbox schedule
    CONFIG = "config"  # the server refuses us (sender, login, policy): all wait, back off
    BROKEN = "broken"  # the connection broke


_POLICY = re.compile(r"^\s*5\.7\.\d")  # enhanced status 5.7.x: security or policy


def _policy(reply: bytes | str | None) -> bool:
    """Whether a reply carries a 5.7.x enhanced status."""
    text = reply.decode("utf-8", "replace") if isinstance(reply, bytes) else reply or ""
    return bool(_POLICY.match(text))


def verdict(exc: smtplib.SMTPException) -> tuple[Verdict, int | None]:
    """Classify a send failure: only a recipient's 5xx refusal (not a 5.7.x policy one) or
    an address the server cannot take (no SMTPUTF8) kills the message; a refused sender,
    a 530 or a 5.7.x on DATA is the operator's to fix, so the queue waits."""
    if isinstance(exc, smtplib.SMTPNotSupportedError):
        return Verdict.DEAD, None
    if isinstance(exc, smtplib.SMTPSenderRefused | smtplib.SMTPAuthenticationError):
        return Verdict.CONFIG, exc.smtp_code
    if isinstance(exc, smtplib.SMTPRecipientsRefused):
        replies = list(exc.recipients.values())
        if not replies:
            return Verdict.BROKEN, None
        code = min(c for c, _ in replies)
        if code == 530:
            return Verdict.CONFIG, code
        if code >= 500 and not any(_policy(m) for _, m in replies):
            return Verdict.DEAD, code
        return Verdict.RETRY, code
    code: int | None = getattr(exc, "smtp_code", None)
    if code is None or code == 421:
        return Verdict.BROKEN, code
    if code == 530 or (code >= 500 and _policy(getattr(exc, "smtp_error", None))):
        return Verdict.CONFIG, code
    return Verdict.RETRY, code
