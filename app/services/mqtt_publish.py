"""MQTT publishing: the fan-out that turns outbox events into messages of channel 'mqtt'
(in the unit of work of the change), and the worker that drains them to the broker.

The worker leases messages (`channel_outbox.claim`: one at a time per incident, alarm or
camera, in order), publishes them QoS 1 and settles each only once the broker's PUBACK is
in. When the broker is away messages are given back untried (the retry schedule is not
spent) and the worker reconnects with backoff; on each (re)connect it says `online`
(retained; its last will says `offline`) and publishes Home Assistant discovery and the
states derived from the database (app/services/mqtt_state.py). Detections are many and
of the moment: they go QoS 0 from the live-event log, not through the outbox."""

from __future__ import annotations

import logging
import threading
import time
from datetime import timedelta
from typing import Any

from sqlalchemy.orm import Session, sessionmaker

from app.services import channel_outbox, mqtt_state, outbox
from app.services import mqtt_topics as mt
from app.services.mqtt_leader import Leader
from app.services.mqtt_link import BrokerConfig, Link, Status, backoff, broker_config

log = logging.getLogger("pitwatch.mqtt")
CHANNEL = "mqtt"
BATCH = 100
ACK_TIMEOUT_S = 10.0
LEASE_S = 60.0
STATE_EVERY_S = 1.0
SWEEP_EVERY_S = 30.0
WORKERS: list[Worker] = []  # this process's running workers (their status, for tests)


def topics_of(settings: Any) -> mt.Topics:
    """The topic layout of the settings."""
    return mt.Topics(settings.mqtt_topic_prefix, settings.mqtt_discovery_prefix)


def fanout(settings: Any) -> outbox.Fanout:
    """The fan-out of MQTT: each outbox event's messages, in the same unit of work."""
    broker_config(settings)  # a CA file that is not there is an error at start
    t = topics_of(settings)

    def fan(session: Session, event_type: str, body: dict[str, Any], _mine: int | None) -> None:
        before = mqtt_state.before_of(session, t, event_type, body)
        for m in mt.life_cycle(t, event_type, body, before):
            outbox.channel_message(session, CHANNEL, m.topic, event_type, m.payload(), m.order_key)

    return fan


class Worker:
    """Drains the 'mqtt' outbox and keeps the derived state published."""

    def __init__(
        self, factory: sessionmaker[Session], settings: Any, stop: threading.Event
    ) -> None:
        self.factory, self.settings, self.stop = factory, settings, stop
        self.cfg: BrokerConfig = broker_config(settings)
        self.topics = topics_of(settings)
        self.status = Status()
        self.status.broker = self.cfg.where
        self.wake = outbox.wake_event()
        self.link: Link | None = None
        self.leader = Leader(factory, settings.mqtt_topic_prefix)
        self.standby = False  # another process holds the publisher lock
        self.schedule = settings.retry_schedule() or channel_outbox.DEFAULT_SCHEDULE
        self.cursor = 0  # the live-event log row detections were relayed up to
        now = mqtt_state.utcnow()
        retain = timedelta(seconds=settings.mqtt_resolved_retain_s)
        self.swept_to = now - retain - timedelta(days=1)  # incidents resolved before: cleared

    def run(self) -> None:
        """Connect, publish, reconnect with backoff, until stopped."""
        attempt = 0
        logged: set[str] = set()  # errors logged in this backoff cycle (each once)
        WORKERS.append(self)
        try:
            while not self.stop.is_set():
                link: Link | None = None
                try:
                    with self.factory() as s:  # the database first: no broker churn while down
                        self.cursor = mqtt_state.newest_event_id(s)  # detections: none of before
                    if not self.leader.acquire():  # another process publishes: stand by
                        self.standby = True
                        self.stop.wait(5.0)
                        continue
                    self.standby = False
                    link = self.link = Link(self.cfg, self.topics, self.status)
                    if link.open():
                        self._session(link)
                        attempt = 0  # a session that ended without error: a fresh cycle
                        logged.clear()
                        link.close(clean=self.stop.is_set())
                        link = None
                except Exception as exc:  # database down, a bad CA file: back off, never die
                    first = (str(exc).splitlines() or [""])[0][:300]
                    why = f"MQTT worker: {type(exc).__name__}: {first}"
                    self.status.last_error, self.status.connected = why, False
                    if why not in logged:
                        logged.add(why)
                        log.error("%s; retrying with backoff", why)
                        log.debug("MQTT worker failure", exc_info=True)
                if link is not None:
                    link.close(clean=False)
                if self.stop.is_set():
                    break
                attempt += 1
                if backoff(attempt) >= 30.0 and backoff(attempt - 1) >= 30.0:
                    logged.clear()  # at the cap: each distinct error again once per 30 s
                self.stop.wait(backoff(attempt))
        finally:
            self.leader.release()
            outbox.drop_wake_event(self.wake)
            WORKERS.remove(self)

    def _session(self, link: Link) -> None:
        """One connection's life: resync everything, then drain and refresh until it drops."""
        published: dict[str, str] = {}
        next_state = next_track = next_sweep = 0.0
        while link.ok and not self.stop.is_set():
            self.wake.clear()
            busy = self.drain(link)
            mono = time.monotonic()
            if mono >= next_state:
                if not self.leader.check():
                    return  # the lock went with its connection: elect again
                self._state(link, published)
                self._detections(link)
                next_state = mono + STATE_EVERY_S
            if mono >= next_track:
                self._machines(link, published)
                next_track = mono + self.settings.mqtt_tracker_every_s
            if mono >= next_sweep:
                self._sweep()
                retain = self.settings.mqtt_resolved_retain_s
                next_sweep = mono + min(SWEEP_EVERY_S, max(1.0, retain / 4))
            if not busy:  # something went: a key's next message may be due right away
                self.wake.wait(STATE_EVERY_S)

    def drain(self, link: Link) -> bool:
        """Publish one batch of due messages; whether it delivered any."""
        jobs = channel_outbox.claim(self.factory, CHANNEL, BATCH, LEASE_S)
        if not jobs:
            return False
        infos = []
        for j in jobs:  # pipelined: different order keys, so their relative order is free
            p = j.payload
            m = mt.Message(
                j.target, str(p.get("body", "")), int(p.get("qos", 1)), bool(p.get("retain"))
            )
            infos.append(link.start(m))
        wait_s = min(ACK_TIMEOUT_S, LEASE_S / 3)  # one deadline for the batch, under the lease
        end = time.monotonic() + wait_s
        delivered = 0
        for j, info in zip(jobs, infos, strict=True):
            if link.ok and link.finish(info, max(0.0, end - time.monotonic())):
                got = channel_outbox.settle(self.factory, j, None, self.schedule)
                self.status.delivered += 1
                delivered += 1
                if got == "lost":  # the lease ran out first: another worker may send it too
                    log.warning("MQTT message %s: lease lost before its PUBACK was settled", j.id)
                continue
            if link.ok:  # no PUBACK in time: drop the connection, give back the rest
                self.status.last_error = f"no PUBACK from {self.cfg.where} in {wait_s:g} s"
                log.warning("MQTT %s; reconnecting", self.status.last_error)
                link.close(clean=False)
            # untried as far as we know (a PUBACK lost with the connection: a duplicate later)
            if channel_outbox.settle(self.factory, j, "no PUBACK", give_back=True) == "lost":
                log.warning("MQTT message %s: lease lost before it was given back", j.id)
        return delivered > 0 and link.ok

    def _publish(self, link: Link, msgs: list[mt.Message], published: dict[str, str]) -> None:
        """Send what changed since the last publication on this connection."""
        fresh = [m for m in msgs if published.get(m.topic) != m.body]
        infos = [link.start(m) for m in fresh]
        for m, info in zip(fresh, infos, strict=True):
            if link.finish(info, ACK_TIMEOUT_S):
                published[m.topic] = m.body

    def _state(self, link: Link, published: dict[str, str]) -> None:
        """Discovery configs and camera states."""
        with self.factory() as s:
            states = mqtt_state.camera_states(s)
        self._publish(
            link,
            mqtt_state.camera_messages(self.topics, states, self.settings.mqtt_discovery),
            published,
        )

    def _machines(self, link: Link, published: dict[str, str]) -> None:
        """Tracked machines: discovery config, position; removed once they are gone."""
        st, t = self.settings, self.topics
        now = mqtt_state.utcnow()
        with self.factory() as s:
            active = mqtt_state.machines(s, now, st.mqtt_tracker_active_s)
            gone = mqtt_state.gone_machines(s, now, st.mqtt_tracker_active_s, 86400.0)
        msgs: list[mt.Message] = []
        for a in active:
            tid = int(a["site_track_id"])
            if st.mqtt_discovery:
                topic, cfg = mt.machine_config(t, tid, str(a["class"]))
                msgs.append(mt.Message(topic, mt.dumps(cfg), 1, True))
            msgs.append(mt.Message(t.machine(tid), mt.dumps(a), 0, True))
        ids = {int(a["site_track_id"]) for a in active}
        for tid in gone:
            if tid not in ids:
                msgs.append(mt.Message(mt.machine_config(t, tid, "")[0], "", 1, True))
                msgs.append(mt.Message(t.machine(tid), "", 1, True))
        self._publish(link, msgs, published)

    def _detections(self, link: Link) -> None:
        """detection.located of the live log, QoS 0, best effort."""
        with self.factory() as s:
            msgs, self.cursor = mqtt_state.detections_since(s, self.topics, self.cursor)
        for m in msgs:
            link.start(m)

    def _sweep(self) -> None:
        """Clear the retained topic of incidents resolved long enough ago."""
        end = mqtt_state.utcnow() - timedelta(seconds=self.settings.mqtt_resolved_retain_s)
        if end <= self.swept_to:
            return
        with self.factory() as s:
            if mqtt_state.clear_resolved(s, self.topics, self.swept_to, end):
                s.commit()
        self.swept_to = end


def start(
    factory: sessionmaker[Session], settings: Any, name: str
) -> tuple[threading.Thread, threading.Event]:
    """Start the MQTT worker thread: (thread, stop event)."""
    stop = threading.Event()
    w = Worker(factory, settings, stop)
    th = threading.Thread(target=w.run, name=f"pitwatch-mqtt-{name}", daemon=True)
    th.worker = w  # type: ignore[attr-defined]
    th.start()
    return th, stop


def status(session: Session, settings: Any) -> dict[str, Any]:
    """MQTT as this process sees it: configured, the broker (no credentials), its
    worker's connection and last error (None when no worker runs here), the backlog."""
    on = getattr(settings, "mqtt_url", None) is not None
    w = WORKERS[0] if WORKERS else None
    return {
        "enabled": on,
        "broker": broker_config(settings).where if on else None,
        "topic_prefix": settings.mqtt_topic_prefix,
        "worker_here": w is not None,
        "standby": w.standby if w else None,
        "connected": w.status.connected if w else None,
        "last_error": w.status.last_error if w else None,
        "connects": w.status.connects if w else 0,
        "delivered": w.status.delivered if w else 0,
        "backlog": channel_outbox.backlog(session, CHANNEL),
    }
