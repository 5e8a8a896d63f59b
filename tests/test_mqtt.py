"""MQTT publishing against real Mosquitto brokers with a real subscriber: the incident
life-cycle on <p>/events and retained on <p>/incidents/<id>, in order; availability and the
last will; Home Assistant discovery; machines as device_trackers; a broker that goes down
loses nothing; a wrong password is refused with a clear error."""

from __future__ import annotations

import getpass
import itertools
import json
import logging
import math
import os
import shutil
import socket
import subprocess
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import paho.mqtt.client as mqtt
import pytest
from fastapi.testclient import TestClient
from paho.mqtt.enums import CallbackAPIVersion
from pydantic import SecretStr, ValidationError
from sqlalchemy import create_engine, func, select
from sqlalchemy.orm import Session

from app.config import Settings
from app.db.webhook_models import OutboxMessage
from app.main import create_app
from app.services.mqtt_link import broker_config
from tests.conftest import ADMIN, make_settings
from tests.ingest_helpers import t0
from tests.test_incidents_api import _see, _site

MOSQUITTO = "/usr/sbin/mosquitto"
PASSWD = shutil.which("mosquitto_passwd")


@dataclass
class Got:
    """One received message."""

    topic: str
    body: str
    retain: bool
    dup: bool = False

    def json(self) -> Any:
        """The body as JSON."""
        return json.loads(self.body)


@dataclass
class Sub:
    """A real subscriber: every message under its filters, in arrival order."""

    port: int
    filters: list[str]
    client_id: str = field(default_factory=lambda: f"sub-{uuid.uuid4().hex[:8]}")
    persistent: bool = False
    got: list[Got] = field(default_factory=list)
    ready: threading.Event = field(default_factory=threading.Event)
    subscribed: threading.Event = field(default_factory=threading.Event)

    def __post_init__(self) -> None:
        self._cv = threading.Condition()
        c = mqtt.Client(
            callback_api_version=CallbackAPIVersion.VERSION2,
            client_id=self.client_id,
            clean_session=not self.persistent,
        )
        c.on_connect = self._on_connect
        c.on_message = self._on_message
        c.on_subscribe = self._on_subscribe
        c.reconnect_delay_set(0.1, 0.5)
        self.c = c

    def _on_connect(self, c: Any, _u: Any, flags: Any, reason: Any, _p: Any) -> None:
        if not reason.is_failure:
            c.subscribe([(f, 1) for f in self.filters])
            self.ready.set()

    def _on_subscribe(self, _c: Any, _u: Any, _mid: Any, _rc: Any, _p: Any) -> None:
        self.subscribed.set()

    def _on_message(self, _c: Any, _u: Any, m: mqtt.MQTTMessage) -> None:
        with self._cv:
            self.got.append(Got(m.topic, m.payload.decode(), bool(m.retain), bool(m.dup)))
            self._cv.notify_all()

    def __enter__(self) -> Sub:
        self.c.connect("127.0.0.1", self.port)
        self.c.loop_start()
        assert self.ready.wait(20), "subscriber did not connect"
        assert self.subscribed.wait(20), "no SUBACK"
        return self

    def __exit__(self, *_: Any) -> None:
        self.c.disconnect()
        self.c.loop_stop()

    def on(self, topic: str) -> list[Got]:
        """What arrived on one topic."""
        with self._cv:
            return [g for g in self.got if g.topic == topic]

    def wait(self, pred: Callable[[Sub], bool], timeout: float = 30.0, what: str = "") -> None:
        """Until `pred` holds."""
        end = time.monotonic() + timeout
        with self._cv:
            while not pred(self):
                left = end - time.monotonic()
                if left <= 0:
                    seen = [(g.topic, g.body[:80]) for g in self.got][-30:]
                    raise AssertionError(f"timed out waiting for {what}; got {seen}")
                self._cv.wait(min(left, 0.2))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Broker:
    """A private Mosquitto on a free port (stop / start keep its persistence file)."""

    dir: Path
    extra: str = ""
    port: int = field(default_factory=_free_port)
    proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        """Run it and wait until it listens."""
        conf = self.dir / "mosquitto.conf"
        conf.write_text(
            f"listener {self.port} 127.0.0.1\nuser {getpass.getuser()}\npersistence true\n"
            f"persistence_location {self.dir}/\n{self.extra}"
        )
        self.proc = subprocess.Popen([MOSQUITTO, "-c", str(conf)], stderr=subprocess.DEVNULL)
        end = time.monotonic() + 30
        while time.monotonic() < end:
            try:
                socket.create_connection(("127.0.0.1", self.port), 0.2).close()
                return
            except OSError:
                time.sleep(0.05)
        raise AssertionError("mosquitto did not start")

    def stop(self) -> None:
        """Terminate it (it saves its persistence file)."""
        if self.proc is not None:
            self.proc.terminate()
            self.proc.wait(10)
            self.proc = None


@pytest.fixture
def broker(tmp_path: Path) -> Iterator[Broker]:
    """A private broker, anonymous."""
    b = Broker(tmp_path / "broker", "allow_anonymous true\n")
    b.dir.mkdir()
    b.start()
    yield b
    b.stop()


def _settings(db_url: str, tmp_path: Path, port: int, **kw: Any) -> tuple[Settings, str, str]:
    prefix, disc = f"pw{uuid.uuid4().hex[:8]}", f"ha{uuid.uuid4().hex[:8]}"
    kw.setdefault("mqtt_url", SecretStr(f"mqtt://127.0.0.1:{port}"))
    s = make_settings(db_url, tmp_path, mqtt_topic_prefix=prefix, mqtt_discovery_prefix=disc, **kw)
    return s, prefix, disc


def _worker(prefix: str) -> Any:
    """The running MQTT worker of the app with this prefix."""
    for th in threading.enumerate():
        w = getattr(th, "worker", None)
        if w is not None and w.topics.prefix == prefix and th.is_alive():
            return w
    raise AssertionError("no MQTT worker running")


def _until(pred: Callable[[], bool], timeout: float = 30.0) -> None:
    end = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < end, "timed out"
        time.sleep(0.05)


def _clear_retained(port: int, topics: set[str]) -> None:
    """Leave the shared broker as it was: empty retained messages on the test's topics."""
    c = mqtt.Client(callback_api_version=CallbackAPIVersion.VERSION2)
    c.connect("127.0.0.1", port)
    c.loop_start()
    for t in sorted(topics):
        c.publish(t, b"", qos=1, retain=True).wait_for_publish(5)
    c.disconnect()
    c.loop_stop()


def _pending(db_url: str) -> int:
    eng = create_engine(db_url)
    with Session(eng) as db:
        n = db.scalar(
            select(func.count())
            .select_from(OutboxMessage)
            .where(OutboxMessage.channel == "mqtt", OutboxMessage.status == "pending")
        )
    eng.dispose()
    return int(n or 0)


def _events(sub: Sub, prefix: str, iid: int) -> list[dict[str, Any]]:
    out = [g.json() for g in sub.on(f"{prefix}/events")]
    return [e for e in out if e["object"] == "incident" and e["after"]["id"] == iid]


def test_incident_life_cycle_reaches_a_subscriber_in_order(db_url: str, tmp_path: Path) -> None:
    settings, p, disc = _settings(
        db_url,
        tmp_path,
        1883,
        mqtt_resolved_retain_s=30.0,
        mqtt_tracker_active_s=7200.0,
        mqtt_tracker_every_s=1.0,
    )
    with Sub(1883, [f"{p}/#", f"{disc}/#"]) as sub:
        with TestClient(create_app(settings)) as c:
            s, t = _site(c), t0()
            sub.wait(
                lambda x: any(g.body == "online" for g in x.on(f"{p}/available")), what="online"
            )
            cam = f"{p}/camera_{s.camera_id}"
            sub.wait(lambda x: bool(x.on(f"{cam}/violation")), what="camera state")
            assert sub.on(f"{cam}/violation")[-1].body == "OFF"
            det = _see(c, s, "cross", t)
            assert det["relation"] == "cross_border"
            _see(c, s, "inside", t + timedelta(seconds=30))  # back inside: incident.ended
            _see(c, s, "cross", t + timedelta(seconds=60))  # out again: incident.updated
            (inc,) = c.get("/api/v1/incidents", headers=ADMIN).json()["items"]
            iid = inc["id"]
            sub.wait(
                lambda x: (
                    (x.on(f"{cam}/violation")[-1].body, x.on(f"{cam}/open_incidents")[-1].body)
                    == ("ON", "1")
                ),
                what="violation ON, 1 open",
            )
            r = c.post(f"/api/v1/incidents/{iid}/acknowledge", headers=ADMIN, json={"note": "seen"})
            assert r.status_code == 200, r.text
            r = c.post(
                f"/api/v1/incidents/{iid}/resolve", headers=ADMIN, json={"disposition": "confirmed"}
            )
            assert r.status_code == 200, r.text
            sub.wait(
                lambda x: any(e["event"] == "incident.resolved" for e in _events(x, p, iid)),
                what="incident.resolved",
            )
            evs = _events(sub, p, iid)
            kinds = [e["event"] for e in evs]
            # every message the outbox holds for the topic, in the outbox's (commit) order
            eng = create_engine(db_url)
            with Session(eng) as db:
                rows = db.scalars(
                    select(OutboxMessage)
                    .where(OutboxMessage.channel == "mqtt", OutboxMessage.target == f"{p}/events")
                    .order_by(OutboxMessage.id)
                ).all()
                want = [
                    r.event_type
                    for r in rows
                    if json.loads(r.payload["body"])["object"] == "incident"
                ]
            eng.dispose()
            assert kinds == want
            assert kinds[0] == "incident.raised" and kinds[-1] == "incident.resolved"
            assert kinds == [
                "incident.raised",
                "incident.ended",
                "incident.updated",
                "incident.acknowledged",
                "incident.resolved",
            ]
            assert [e["type"] for e in evs] == ["new", *["update"] * (len(evs) - 2), "end"]
            assert evs[0]["before"] == evs[0]["after"]  # Frigate: on "new" before = after
            for a, b in itertools.pairwise(evs):  # Frigate's before/after chain
                assert b["before"] == a["after"]
            assert evs[-1]["after"]["status"] == "resolved"
            assert evs[-1]["after"]["disposition"] == "confirmed"
            assert [c["id"] for c in evs[-1]["after"]["cameras"]] == [s.camera_id]
            # a late subscriber gets the incident's latest state, retained
            sub.wait(
                lambda x: any('"resolved"' in g.body for g in x.on(f"{p}/incidents/{iid}")),
                30,
                "retained",
            )
            with Sub(1883, [f"{p}/incidents/+"]) as late:
                late.wait(lambda x: bool(x.on(f"{p}/incidents/{iid}")), 20, "retained incident")
                g = late.on(f"{p}/incidents/{iid}")[0]
                assert g.retain and g.json()["status"] == "resolved" and g.json()["id"] == iid
            sub.wait(
                lambda x: (
                    (x.on(f"{cam}/violation")[-1].body, x.on(f"{cam}/open_incidents")[-1].body)
                    == ("OFF", "0")
                ),
                what="violation OFF, 0 open",
            )
            # detections go to the camera's topic (QoS 0, from the live log)
            dets = [g.json() for g in sub.on(f"{cam}/detections")]
            assert any(d["relation"] == "cross_border" for d in dets), dets
            # some seconds after the resolution the retained state is cleared
            sub.wait(lambda x: x.on(f"{p}/incidents/{iid}")[-1].body == "", 90, "cleared incident")
            with Sub(1883, [f"{p}/incidents/+"]) as later:
                # a sentinel published after the SUBACK comes after any retained message
                mark = f"{p}/incidents/sentinel"
                pc = mqtt.Client(callback_api_version=CallbackAPIVersion.VERSION2)
                pc.connect("127.0.0.1", 1883)
                pc.loop_start()
                pc.publish(mark, "x", qos=1).wait_for_publish(20)
                later.wait(lambda x: bool(x.on(mark)), 20, "the sentinel")
                pc.disconnect()
                pc.loop_stop()
                assert later.on(f"{p}/incidents/{iid}") == []
            # Home Assistant discovery: valid JSON, required keys, unique ids
            cfgs = {g.topic: g.json() for g in sub.got if g.topic.startswith(disc) and g.body}
            vio = cfgs[f"{disc}/binary_sensor/{p}/camera_{s.camera_id}_violation/config"]
            cnt = cfgs[f"{disc}/sensor/{p}/camera_{s.camera_id}_open_incidents/config"]
            assert vio["state_topic"] == f"{cam}/violation" and vio["payload_on"] == "ON"
            assert cnt["state_topic"] == f"{cam}/open_incidents"
            for cfg in cfgs.values():
                assert {"name", "unique_id", "availability_topic", "device"} <= cfg.keys()
                assert cfg["availability_topic"] == f"{p}/available"
                assert cfg["device"]["identifiers"]
            uids = [cfg["unique_id"] for cfg in cfgs.values()]
            assert len(uids) == len(set(uids))
            # the machine as a device_tracker: its position and gps_accuracy = 95 % radius
            trackers = {k: v for k, v in cfgs.items() if "/device_tracker/" in k}
            assert trackers, list(cfgs)
            (tcfg,) = trackers.values()
            sub.wait(lambda x: bool(x.on(tcfg["json_attributes_topic"])), 20, "the position")
            attrs = sub.on(tcfg["json_attributes_topic"])[-1].json()
            tr = c.get(f"/api/v1/tracks/{attrs['site_track_id']}", headers=ADMIN).json()
            last = tr["points"][-1]
            assert attrs["latitude"] == pytest.approx(last["latitude"], abs=1e-9)
            assert attrs["longitude"] == pytest.approx(last["longitude"], abs=1e-9)
            assert attrs["gps_accuracy"] == pytest.approx(
                last["sigma_m"] * math.sqrt(-2 * math.log(0.05)), abs=0.06
            )
        # a clean stop says offline, retained
        sub.wait(lambda x: x.on(f"{p}/available")[-1].body == "offline", 20, "offline")
    _clear_retained(1883, {g.topic for g in sub.got})


def test_the_last_will_says_offline_when_the_connection_dies(
    tmp_path: Path, broker: Broker
) -> None:
    url = f"sqlite:///{tmp_path / 'lw.db'}"
    from app.db.migrate import upgrade

    upgrade(url)
    settings, p, _ = _settings(url, tmp_path, broker.port)
    with Sub(broker.port, [f"{p}/available"]) as sub:
        with TestClient(create_app(settings)):
            sub.wait(lambda x: [g.body for g in x.got] == ["online"], what="online")
            w = _worker(p)
            _until(lambda: w.status.connects == 1, 20)
            w.link.client.socket().shutdown(socket.SHUT_RDWR)  # dies, no DISCONNECT
            sub.wait(
                lambda x: [g.body for g in x.got] == ["online", "offline", "online"],
                what="will, then online again",
            )
            _until(lambda: w.status.connects == 2, 20)
        want = ["online", "offline", "online", "offline"]
        sub.wait(lambda x: [g.body for g in x.got] == want, 20, "offline at the clean stop")
    with Sub(broker.port, [f"{p}/available"]) as late:  # retained
        late.wait(lambda x: bool(x.got), 20, "retained availability")
        assert late.got[0].body == "offline" and late.got[0].retain


def test_a_broker_outage_loses_nothing_and_keeps_the_order(
    db_url: str, tmp_path: Path, broker: Broker
) -> None:
    settings, p, _ = _settings(db_url, tmp_path, broker.port)
    sub = Sub(broker.port, [f"{p}/events", f"{p}/incidents/+"], persistent=True)
    with sub, TestClient(create_app(settings)) as c:
        s, t = _site(c), t0()
        _see(c, s, "cross", t)
        sub.wait(lambda x: len(x.on(f"{p}/events")) >= 1, what="first event")
        _until(lambda: _pending(db_url) == 0)  # what was sent so far is acknowledged
        broker.stop()
        # while the broker is away: more of this incident, and a second machine's incident
        _see(c, s, "cross", t + timedelta(seconds=90))
        _see(c, s, "cross", t + timedelta(seconds=100), track="ex-2")
        incs = c.get("/api/v1/incidents", headers=ADMIN).json()["items"]
        for inc in incs:
            r = c.post(f"/api/v1/incidents/{inc['id']}/acknowledge", headers=ADMIN, json={})
            assert r.status_code == 200, r.text
        r = c.post(
            f"/api/v1/incidents/{incs[0]['id']}/resolve",
            headers=ADMIN,
            json={"disposition": "confirmed"},
        )
        assert r.status_code == 200, r.text
        eng = create_engine(db_url)
        with Session(eng) as db:
            pending = db.scalars(
                select(OutboxMessage).where(
                    OutboxMessage.channel == "mqtt", OutboxMessage.status == "pending"
                )
            ).all()
            assert pending  # waiting, none delivered nor dead
        time.sleep(2.5)
        broker.start()
        up = time.monotonic()
        sub.wait(
            lambda x: any(g.json()["event"] == "incident.resolved" for g in x.on(f"{p}/events")),
            40,
            "the messages enqueued while the broker was down",
        )
        with Session(eng) as db:
            rows = db.scalars(
                select(OutboxMessage)
                .where(OutboxMessage.channel == "mqtt", OutboxMessage.target == f"{p}/events")
                .order_by(OutboxMessage.id)
            ).all()
            want = [json.loads(r.payload["body"]) for r in rows]
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and db.scalar(
                select(OutboxMessage.id).where(
                    OutboxMessage.channel == "mqtt", OutboxMessage.status != "delivered"
                )
            ):
                time.sleep(0.2)
                db.expire_all()
            left = db.scalars(
                select(OutboxMessage).where(
                    OutboxMessage.channel == "mqtt", OutboxMessage.status != "delivered"
                )
            ).all()
            tries = db.execute(
                select(OutboxMessage.attempts, OutboxMessage.last_error).where(
                    OutboxMessage.channel == "mqtt"
                )
            ).all()
        eng.dispose()
        print(f"broker back: {len(tries)} messages delivered in {time.monotonic() - up:.2f} s")
        assert left == []
        # given back untried while the broker was away: each took one counted attempt
        assert {a for a, _ in tries} == {1}, tries
        sub.wait(lambda x: len(x.on(f"{p}/events")) >= len(want), 30, "every event")

        def per_key(evs: list[dict[str, Any]]) -> dict[str, list[str]]:
            out: dict[str, list[str]] = {}
            for e in evs:
                out.setdefault(f"{e['object']}:{e['after']['id']}", []).append(e["event"])
            return out

        raw = sub.on(f"{p}/events")
        seen: set[str] = set()
        got = []
        for g in raw:  # QoS 1 is at least once: a copy (dup flag or not) has the same id
            e = g.json()
            if e["id"] in seen:
                continue
            seen.add(e["id"])
            got.append(e)
        assert [e["id"] for e in got] and len(got) == len(want)  # none lost
        assert {e["id"] for e in got} == {w["id"] for w in want}
        assert per_key(got) == per_key(want)  # each incident's and alarm's in order
        (inc_key,) = [k for k in per_key(got) if k.startswith("incident:")]
        assert per_key(got)[inc_key] == [
            "incident.raised",
            "incident.updated",
            "incident.acknowledged",
            "incident.resolved",
        ]
        iid = int(inc_key.split(":")[1])
        sub.wait(lambda x: '"resolved"' in x.on(f"{p}/incidents/{iid}")[-1].body, 30, "state")


@pytest.mark.skipif(PASSWD is None, reason="mosquitto_passwd is not installed")
def test_a_wrong_password_is_refused_with_a_clear_error(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    d = tmp_path / "broker"
    d.mkdir()
    pwfile = d / "passwd"
    subprocess.run([PASSWD, "-c", "-b", str(pwfile), "pit", "s3cret-pw"], check=True)
    pwfile.chmod(0o600)
    b = Broker(d, f"allow_anonymous false\npassword_file {pwfile}\n")
    b.start()
    url = f"sqlite:///{tmp_path / 'pw.db'}"
    from app.db.migrate import upgrade

    upgrade(url)
    try:
        bad, p, _ = _settings(
            url,
            tmp_path,
            b.port,
            mqtt_url=SecretStr(f"mqtt://pit:wrong-pw-123@127.0.0.1:{b.port}"),
        )
        caplog.set_level(logging.INFO, "pitwatch.mqtt")
        with TestClient(create_app(bad)) as c:
            w = _worker(p)
            end = time.monotonic() + 30
            while w.status.last_error is None and time.monotonic() < end:
                time.sleep(0.05)
            assert not w.status.connected
            err = w.status.last_error or ""
            assert "refused" in err and f"127.0.0.1:{b.port}" in err, err
            assert "PITWATCH_MQTT_PASSWORD" in err and "wrong-pw-123" not in err
            r = c.get("/api/v1/mqtt/status", headers=ADMIN)
            assert r.status_code == 200, r.text
            st = r.json()
            assert (st["enabled"], st["worker_here"], st["connected"]) == (True, True, False)
            assert st["last_error"] == err and st["broker"] == f"mqtt://127.0.0.1:{b.port}"
            assert "wrong-pw-123" not in r.text
            assert c.get("/api/v1/mqtt/status").status_code == 401
        assert "refused the connection" in caplog.text and "wrong-pw-123" not in caplog.text
        good, p2, _ = _settings(
            url,
            tmp_path,
            b.port,
            mqtt_url=SecretStr(f"mqtt://pit@127.0.0.1:{b.port}"),
            mqtt_password=SecretStr("s3cret-pw"),
        )
        with TestClient(create_app(good)):
            w = _worker(p2)
            end = time.monotonic() + 30
            while not w.status.connected and time.monotonic() < end:
                time.sleep(0.05)
            assert w.status.connected and w.status.last_error is None
        assert "s3cret-pw" not in caplog.text
    finally:
        b.stop()


def test_bad_mqtt_settings_are_clear_errors_at_start(tmp_path: Path) -> None:
    for url, why in [
        ("http://h:1883", "must start with mqtt:// or mqtts://"),
        ("mqtt://:pw@:1883", "has no host"),
        ("mqtt://u:topsecret@h:99999", "port"),
    ]:
        with pytest.raises(ValidationError) as e:
            Settings(mqtt_url=url)  # type: ignore[arg-type]
        assert why in str(e.value) and "topsecret" not in str(e.value)
    for bad in ["a/#", "two/levels", "site a", "x" * 65, ""]:
        with pytest.raises(ValidationError, match="PITWATCH_MQTT_TOPIC_PREFIX"):
            Settings(mqtt_topic_prefix=bad)
    assert Settings(mqtt_topic_prefix="north_pit-2").mqtt_topic_prefix == "north_pit-2"
    notpem = tmp_path / "not.pem"
    notpem.write_text("this is not a certificate\n")
    s = make_settings(
        f"sqlite:///{tmp_path / 'x.db'}",
        tmp_path,
        mqtt_url=SecretStr("mqtts://h"),
        mqtt_ca_file=notpem,
    )
    with pytest.raises(ValueError, match="not a PEM CA bundle"):
        create_app(s)
    s = make_settings(
        f"sqlite:///{tmp_path / 'x.db'}",
        tmp_path,
        mqtt_url=SecretStr("mqtt://h"),
        mqtt_client_id="shared",
    )
    assert broker_config(s).client_id == f"shared-{os.getpid()}"  # two processes never collide
    s = make_settings(
        f"sqlite:///{tmp_path / 'x.db'}",
        tmp_path,
        mqtt_url=SecretStr("mqtts://h"),
        mqtt_ca_file=tmp_path / "missing.pem",
    )
    with pytest.raises(ValueError, match="PITWATCH_MQTT_CA_FILE"):
        create_app(s)
    assert "topsecret" not in repr(Settings(mqtt_url="mqtt://u:topsecret@h"))  # type: ignore[arg-type]


def test_a_machine_leaves_home_assistant_once_unseen(db_url: str, tmp_path: Path) -> None:
    settings, p, disc = _settings(
        db_url, tmp_path, 1883, mqtt_tracker_active_s=10.0, mqtt_tracker_every_s=0.5
    )
    with Sub(1883, [f"{p}/machines/#", f"{disc}/device_tracker/#"]) as sub:
        with TestClient(create_app(settings)) as c:
            s = _site(c)
            _see(c, s, "inside", datetime.now(UTC))
            sub.wait(lambda x: any(g.body for g in x.got), 9, "a device_tracker config")
            (topic,) = {g.topic for g in sub.got if g.topic.endswith("/config")}
            cfg = json.loads(sub.on(topic)[0].body)
            assert cfg["source_type"] == "gps" and cfg["unique_id"].startswith(p)
            at = cfg["json_attributes_topic"]
            sub.wait(lambda x: bool(x.on(at)), 9, "the position")
            attrs = sub.on(at)[0].json()
            assert attrs["gps_accuracy"] > 0 and -90 <= attrs["latitude"] <= 90
            # unseen for longer than the active window: config and attributes cleared
            sub.wait(lambda x: x.on(topic)[-1].body == "", 25, "the config removed")
            sub.wait(lambda x: x.on(at)[-1].body == "", 25, "the position removed")
        _clear_retained(1883, {g.topic for g in sub.got})


def test_mqtt_status_when_off(client: TestClient) -> None:
    r = client.get("/api/v1/mqtt/status", headers=ADMIN)
    assert r.status_code == 200, r.text
    st = r.json()
    assert (st["enabled"], st["broker"], st["worker_here"], st["connected"]) == (
        False,
        None,
        False,
        None,
    )
    assert st["backlog"] == 0


def test_one_publisher_per_database_on_postgresql(pg_url: str, tmp_path: Path) -> None:
    from app.db.engine import make_engine, make_session_factory
    from app.services import mqtt_publish

    settings, p, _ = _settings(pg_url, tmp_path, 1883, mqtt_discovery=False)
    eng = make_engine(pg_url)
    f = make_session_factory(eng)
    (a, stop_a), (b, stop_b) = (mqtt_publish.start(f, settings, n) for n in ("a", "b"))
    try:
        wa, wb = a.worker, b.worker  # type: ignore[attr-defined]
        _until(lambda: wa.status.connected or wb.status.connected, 30)
        _until(lambda: wa.standby or wb.standby, 30)
        lead = wa if wa.status.connected else wb
        stand = wb if lead is wa else wa
        assert stand.standby and not stand.status.connected and lead.status.connects == 1
        (stop_a if lead is wa else stop_b).set()  # the publisher stops: the standby takes over
        (a if lead is wa else b).join(20)
        _until(lambda: stand.status.connected and not stand.standby, 30)
    finally:
        stop_a.set()
        stop_b.set()
        a.join(20)
        b.join(20)
        eng.dispose()
    _clear_retained(1883, {f"{p}/available"})


def test_a_database_that_is_down_backs_off_without_touching_the_broker(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    from app.db.engine import make_engine, make_session_factory
    from app.services import mqtt_publish

    url = f"postgresql+psycopg://nobody:pw@127.0.0.1:{_free_port()}/nope"
    settings, _p, _ = _settings(url, tmp_path, 1883)
    eng = make_engine(url)
    caplog.set_level(logging.INFO, "pitwatch.mqtt")
    th, stop = mqtt_publish.start(make_session_factory(eng), settings, "dbdown")
    try:
        w = th.worker  # type: ignore[attr-defined]
        _until(lambda: w.status.last_error is not None, 20)
        time.sleep(3.5)  # attempts at 0, 1 and 3 s: each logged once, no broker connection
        assert th.is_alive() and w.status.connects == 0 and not w.status.connected
        assert "OperationalError" in (w.status.last_error or "")
        assert caplog.text.count("retrying with backoff") == 1, caplog.text
    finally:
        stop.set()
        th.join(20)
        eng.dispose()
