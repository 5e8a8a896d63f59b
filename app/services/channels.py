"""Notification channels besides webhooks (MQTT, e-mail): fan-out into the outbox and the
workers that drain it; each configured by the settings, all off by default."""

from __future__ import annotations

import threading
from typing import Any

from sqlalchemy.orm import Session, sessionmaker

from app.services.outbox import FANOUT_KEY, Fanout


def fanouts(settings: Any) -> list[Fanout]:
    """The fan-outs of the channels the settings turn on."""
    out: list[Fanout] = []
    # each channel appends its fan-out here when configured (see app/services/mqtt_*.py,
    # app/services/mail_*.py)
    if getattr(settings, "smtp_host", None):
        from app.services import mail_send

        out.append(mail_send.fanout)
    if getattr(settings, "mqtt_url", None) is not None:
        from app.services import mqtt_publish

        out.append(mqtt_publish.fanout(settings))
    return out


def install(factory: sessionmaker[Session], settings: Any) -> None:
    """Have every session of `factory` fan each outbox event out to the configured channels."""
    factory.kw.setdefault("info", {})[FANOUT_KEY] = fanouts(settings)


def start(
    factory: sessionmaker[Session], settings: Any, name: str
) -> list[tuple[threading.Thread, threading.Event]]:
    """Start the configured channels' workers: (thread, stop event) each."""
    out: list[tuple[threading.Thread, threading.Event]] = []
    # each channel starts its worker here when configured
    if getattr(settings, "smtp_host", None):
        from app.services import mail_send

        out.append(mail_send.start_worker(factory, settings, name))
    if getattr(settings, "mqtt_url", None) is not None:
        from app.services import mqtt_publish

        out.append(mqtt_publish.start(factory, settings, name))
    return out


def stop(workers: list[tuple[threading.Thread, threading.Event]], timeout_s: float = 20) -> None:
    """Stop channel workers and wait for them."""
    for _, ev in workers:
        ev.set()
    for t, _ in workers:
        t.join(timeout=timeout_s)
