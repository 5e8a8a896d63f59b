"""One connection to the MQTT broker (paho-mqtt 2.x): TLS, login, the last will, publish
and wait for the broker's acknowledgement. A connection that drops is thrown away (its
unacknowledged messages go back to the outbox, not to paho's own resend queue), so the
worker decides what is sent again and in which order."""

from __future__ import annotations

import logging
import os
import socket
import ssl
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import paho.mqtt.client as mqtt
from paho.mqtt.enums import CallbackAPIVersion

from app.config import mqtt_parts
from app.services.mqtt_topics import Message, Topics

log = logging.getLogger("pitwatch.mqtt")


@dataclass(frozen=True)
class BrokerConfig:
    """Where and how to connect (the password is never logged nor shown)."""

    host: str
    port: int
    tls: bool
    username: str | None
    password: str | None = field(repr=False)
    ca_file: str | None
    client_id: str

    @property
    def where(self) -> str:
        """The broker without credentials, for logs and status."""
        return f"{'mqtts' if self.tls else 'mqtt'}://{self.host}:{self.port}"


def broker_config(settings: Any) -> BrokerConfig:
    """The broker of the settings (PITWATCH_MQTT_URL and the MQTT_* overrides)."""
    tls, host, port, user, pw = mqtt_parts(settings.mqtt_url.get_secret_value())
    if settings.mqtt_username:
        user = settings.mqtt_username
    if settings.mqtt_password is not None:
        pw = settings.mqtt_password.get_secret_value()
    ca = str(settings.mqtt_ca_file) if settings.mqtt_ca_file else None
    if ca and not os.path.isfile(ca):
        raise ValueError(f"PITWATCH_MQTT_CA_FILE: no such file: {ca}")
    if ca:
        try:
            ssl.create_default_context(cafile=ca)
        except (ssl.SSLError, OSError, ValueError) as exc:
            raise ValueError(f"PITWATCH_MQTT_CA_FILE: not a PEM CA bundle: {ca} ({exc})") from exc
    # the pid always: two processes sharing a configured id would throw each other off
    base = settings.mqtt_client_id or f"pitwatch-{socket.gethostname()}"
    cid = f"{base[:54]}-{os.getpid()}"
    return BrokerConfig(host, port, tls, user, pw, ca, cid)


@dataclass
class Status:
    """What the worker last knew of the broker (for logs, tests and the health page)."""

    broker: str = ""
    connected: bool = False
    last_error: str | None = None
    connects: int = 0
    delivered: int = 0


class Link:
    """One connected session; `ok` turns False for good when it drops."""

    def __init__(self, cfg: BrokerConfig, topics: Topics, status: Status) -> None:
        self.cfg, self.topics, self.status = cfg, topics, status
        self._connack = threading.Event()
        self._reason: str | None = None
        self.ok = self._closing = False
        self._net: threading.Thread | None = None
        c = mqtt.Client(
            callback_api_version=CallbackAPIVersion.VERSION2,
            client_id=cfg.client_id,
            protocol=mqtt.MQTTv311,
            clean_session=True,
        )
        c.will_set(topics.available, "offline", qos=1, retain=True)
        if cfg.username is not None:
            c.username_pw_set(cfg.username, cfg.password)
        if cfg.tls:
            c.tls_set(ca_certs=cfg.ca_file, cert_reqs=ssl.CERT_REQUIRED)
        c.on_connect = self._on_connect
        c.on_disconnect = self._on_disconnect
        c.max_inflight_messages_set(100)
        self.client = c

    def _on_connect(self, _c: Any, _u: Any, _f: Any, reason: Any, _p: Any) -> None:
        if reason.is_failure:
            self._reason = str(reason)
        else:
            self.ok = True
        self._connack.set()

    def _loop(self) -> None:
        """The connection's network loop; it ends with the connection (no reconnect here:
        the worker opens a new Link, so nothing unacknowledged is resent behind its back)."""
        while not self._closing:
            if self.client.loop(timeout=0.2) != mqtt.MQTT_ERR_SUCCESS:
                self.ok = False
                self.status.connected = False
                self._connack.set()
                return

    def _on_disconnect(self, _c: Any, _u: Any, _f: Any, reason: Any, _p: Any) -> None:
        if self.ok and not self._closing:
            self.status.last_error = f"connection to {self.cfg.where} lost: {reason}"
            log.warning("MQTT %s", self.status.last_error)
        self.ok = False
        self.status.connected = False

    def open(self, timeout_s: float = 10.0) -> bool:
        """Connect and say `online`; False (with status.last_error) when it did not work."""
        try:
            self.client.connect(self.cfg.host, self.cfg.port, keepalive=30)
        except (OSError, ssl.SSLError) as exc:
            return self._failed(f"cannot reach MQTT broker {self.cfg.where}: {exc}")
        self._net = threading.Thread(target=self._loop, name="pitwatch-mqtt-net", daemon=True)
        self._net.start()
        if not self._connack.wait(timeout_s):
            hint = "" if self.cfg.tls else " (a TLS port? use mqtts://)"
            return self._failed(f"MQTT broker {self.cfg.where} did not answer the CONNECT{hint}")
        if not self.ok:
            hint = ""
            if "password" in (self._reason or "").lower() or "authori" in (self._reason or ""):
                hint = " (check PITWATCH_MQTT_USERNAME / PITWATCH_MQTT_PASSWORD or the URL)"
            return self._failed(
                f"MQTT broker {self.cfg.where} refused the connection: {self._reason}{hint}"
            )
        if not self.send(Message(self.topics.available, "online", 1, True), timeout_s):
            return self._failed(f"MQTT broker {self.cfg.where} did not take 'online'")
        self.status.connected, self.status.last_error = True, None
        self.status.connects += 1
        log.info("MQTT connected to %s as %s", self.cfg.where, self.cfg.client_id)
        return True

    def _failed(self, why: str) -> bool:
        if why != self.status.last_error:
            log.error("%s", why)
        self.status.last_error, self.status.connected = why, False
        self.close(clean=False)
        return False

    def start(self, m: Message) -> mqtt.MQTTMessageInfo | None:
        """Hand one message to the connection (None: it is not connected)."""
        if not self.ok:
            return None
        try:
            info = self.client.publish(m.topic, m.body.encode(), qos=m.qos, retain=m.retain)
        except (RuntimeError, ValueError):
            return None
        return info if info.rc == mqtt.MQTT_ERR_SUCCESS else None

    def finish(self, info: mqtt.MQTTMessageInfo | None, timeout_s: float) -> bool:
        """Wait for the broker's PUBACK (QoS 1) or the write (QoS 0); whether it came."""
        if info is None:
            return False
        end = time.monotonic() + timeout_s
        try:  # in short steps: a connection that drops meanwhile ends the wait
            while not info.is_published() and self.ok and time.monotonic() < end:
                info.wait_for_publish(0.1)
        except (RuntimeError, ValueError):
            return False
        return info.is_published() and self.ok

    def send(self, m: Message, timeout_s: float) -> bool:
        """Publish one message and wait for it to be taken."""
        return self.finish(self.start(m), timeout_s)

    def close(self, clean: bool = True) -> None:
        """Say `offline` (clean) and disconnect; a dirty close leaves it to the last will."""
        if clean and self.ok:
            self.send(Message(self.topics.available, "offline", 1, True), 5.0)
        self._closing = True
        try:
            self.client.disconnect()
        except Exception:  # already gone
            log.debug("MQTT disconnect failed", exc_info=True)
        self._closing = True
        if self._net is not None and self._net is not threading.current_thread():
            self._net.join(timeout=5)
        self.ok = False
        self.status.connected = False


def backoff(attempt: int, low: float = 1.0, high: float = 30.0) -> float:
    """Seconds before reconnect attempt `attempt` (1, 2, 4, ... up to `high`)."""
    return min(high, low * 2 ** max(0, attempt - 1))


def wait(stop: threading.Event, seconds: float) -> bool:
    """Sleep unless stopped; True when stopped."""
    end = time.monotonic() + seconds
    return stop.wait(max(0.0, end - time.monotonic()))
