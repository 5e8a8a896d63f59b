"""Issue 14, defects 4-6: a bad receiver holds only its own slots and no longer than the
deadline, the connection goes to the address that was checked, and every IANA
special-purpose range is refused. Real receivers on loopback, real SQLite and PostgreSQL."""

from __future__ import annotations

import resource
import socket
import ssl
import threading
import time
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from app.db.webhook_models import DeliveryAttempt, OutboxMessage, WebhookEndpoint
from app.main import create_app
from app.services import delivery, netguard, outbox, webhook_http
from app.services.delivery import Deliverer
from app.services.webhooks import blocked_address, new_secret
from tests.conftest import ADMIN, make_settings
from tests.receiver import Receiver, huge_body, trickle


@pytest.fixture
def app_client(db_url: str, tmp_path: Path) -> Iterator[TestClient]:
    """An app without its own worker: the tests run their Deliverers."""
    settings = make_settings(db_url, tmp_path, run_worker=False, webhook_allow_private=True)
    with TestClient(create_app(settings)) as c:
        yield c


def _hook(c: TestClient, rec: Receiver) -> int:
    """Register the receiver for every event; give it the secret."""
    r = c.post("/api/v1/webhooks", headers=ADMIN, json={"url": rec.url, "event_types": ["*"]})
    assert r.status_code == 201, r.text
    rec.secret = r.json()["secret"]
    return int(r.json()["id"])


def _test_message(c: TestClient, ep: int) -> int:
    """Queue a webhook.test message; its outbox id."""
    r = c.post(f"/api/v1/webhooks/{ep}/test", headers=ADMIN)
    assert r.status_code == 202, r.text
    return int(r.json()["id"])


def _attempts(factory: sessionmaker[Session], ep: int) -> list[DeliveryAttempt]:
    """The delivery log of an endpoint, oldest first."""
    with factory() as s:
        q = select(DeliveryAttempt).where(DeliveryAttempt.endpoint_id == ep)
        return list(s.scalars(q.order_by(DeliveryAttempt.id)))


def _run(d: Deliverer, poll_s: float = 0.05) -> tuple[threading.Thread, threading.Event]:
    """Run a Deliverer in a thread; (thread, stop)."""
    stop = threading.Event()
    t = threading.Thread(target=d.run, args=(stop, poll_s), daemon=True)
    t.start()
    return t, stop


def _halt(*workers: tuple[threading.Thread, threading.Event]) -> None:
    """Stop Deliverers and wait for them."""
    for _, stop in workers:
        stop.set()
    outbox.WAKE.set()
    for t, _ in workers:
        t.join(30)


def wait_for(pred: Any, timeout: float) -> bool:
    """Poll until pred() holds."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.05)
    return bool(pred())


# 4. one bad receiver must not stall deliveries


def test_trickling_receiver_holds_only_its_slots_until_the_deadline(
    app_client: TestClient,
) -> None:
    """A receiver that sends a byte every 1.5 s: another endpoint's message goes out while
    it is in flight; the attempt ends at the 5 s deadline, recorded as failed."""
    c = app_client
    factory = c.app.state.session_factory  # type: ignore[attr-defined]
    slow, ok = Receiver().start(), Receiver().start()
    slow.respond = trickle(1.5)
    try:
        slow_ep, ok_ep = _hook(c, slow), _hook(c, ok)
        for _ in range(3):  # queued first: the slow endpoint's messages are due first
            _test_message(c, slow_ep)
        _test_message(c, ok_ep)
        d = Deliverer(factory, "w1", schedule=(0, 600), timeout_s=5.0, allow_private=True)
        w = _run(d)
        try:
            assert wait_for(lambda: len(slow.got) >= 1, 10)
            assert ok.wait(lambda r: len(r.accepted()) == 1, 10), "the good endpoint waited"
            assert _attempts(factory, slow_ep) == []  # the slow attempt is still in flight
            assert len(slow.got) <= 2  # it holds at most its own slots
            assert wait_for(lambda: len(_attempts(factory, slow_ep)) >= 1, 15)
            first = _attempts(factory, slow_ep)[0]
            assert first.status_code is None and "deadline" in (first.error or ""), first.error
            assert 4500 <= first.duration_ms <= 8000, first.duration_ms
        finally:
            _halt(w)
        with factory() as s:
            msg = s.get(OutboxMessage, first.message_id)
            assert msg is not None and msg.status == "pending" and msg.attempts == 1
            assert "deadline" in (msg.last_error or "")
    finally:
        slow.stop()
        ok.stop()


def test_a_huge_answer_is_read_only_up_to_the_cap(app_client: TestClient) -> None:
    """A 256 MiB answer: the attempt reads a few socket buffers at most, not the body."""
    c = app_client
    factory = c.app.state.session_factory  # type: ignore[attr-defined]
    big = Receiver().start()
    big.respond = huge_body(256 << 20)
    try:
        ep = _hook(c, big)
        mid = _test_message(c, ep)
        before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB
        d = Deliverer(factory, "w1", schedule=(0, 600), timeout_s=20.0, allow_private=True)
        w = _run(d)
        try:
            assert wait_for(lambda: len(_attempts(factory, ep)) == 1, 30)
        finally:
            _halt(w)
        grown_mib = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024
        attempt = _attempts(factory, ep)[0]
        assert attempt.status_code == 200 and attempt.error is None
        assert attempt.duration_ms < 10000
        assert big.sent < 32 << 20, big.sent  # the socket buffers, not 256 MiB
        assert grown_mib < 100, grown_mib
        with factory() as s:
            assert s.get(OutboxMessage, mid).status == "delivered"  # type: ignore[union-attr]
    finally:
        big.stop()


def test_two_workers_send_once_while_a_slow_send_is_in_flight(
    app_client: TestClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The lease outlives the deadline: a second worker never sends the same message again
    while the first still waits for a 4 s answer (LEASE_S is cut to 1 s to show it)."""
    monkeypatch.setattr(delivery, "LEASE_S", 1.0)
    c = app_client
    factory = c.app.state.session_factory  # type: ignore[attr-defined]
    rec = Receiver().start()
    rec.respond = trickle(0.1, b"HTTP/1.1 200 OK\r\nContent-Length: 0\r\n\r\n")  # 3.8 s
    try:
        ep = _hook(c, rec)
        mid = _test_message(c, ep)
        workers = [
            _run(Deliverer(factory, n, schedule=(0, 600), timeout_s=8.0, allow_private=True))
            for n in ("w1", "w2")
        ]
        try:
            assert wait_for(lambda: len(_attempts(factory, ep)) >= 1, 20)
            time.sleep(1.0)
        finally:
            _halt(*workers)
        assert len(rec.got) == 1, [r["id"] for r in rec.got]
        log = _attempts(factory, ep)
        assert len(log) == 1 and log[0].status_code == 200
        with factory() as s:
            m = s.get(OutboxMessage, mid)
            assert m is not None and m.status == "delivered" and m.attempts == 1
    finally:
        rec.stop()


# 5. DNS rebinding


def test_a_rebinding_resolver_never_reaches_loopback(
    db_url: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The attacker's DNS answers a public address, then 127.0.0.1: the delivery connects
    to the address it checked (and fails there), then refuses; loopback gets nothing."""
    rec = Receiver().start()
    with TestClient(create_app(make_settings(db_url, tmp_path, run_worker=False))) as c:
        factory = c.app.state.session_factory  # type: ignore[attr-defined]
        with factory() as s:
            ep = WebhookEndpoint(
                url=f"http://rebind.test:{rec.port}/hook",
                event_types=["*"],
                secret=new_secret(),
                created_by="test",
            )
            s.add(ep)
            s.flush()
            outbox.enqueue(s, "webhook.test", {"message": "x"}, only=ep)
            s.commit()
            ep_id = ep.id
        real = socket.getaddrinfo
        answers: list[str] = []

        def attacker_dns(host: Any, port: Any, *args: Any, **kw: Any) -> Any:
            if host != "rebind.test":
                return real(host, port, *args, **kw)
            answers.append("1.1.1.1" if not answers else "127.0.0.1")
            return [(socket.AF_INET, socket.SOCK_STREAM, 6, "", (answers[-1], port or 0))]

        monkeypatch.setattr(socket, "getaddrinfo", attacker_dns)
        d = Deliverer(factory, "w1", schedule=(0, 0.2, 600), timeout_s=2.0)
        w = _run(d)
        try:
            assert wait_for(lambda: len(_attempts(factory, ep_id)) >= 2 or rec.got, 20)
        finally:
            _halt(w)
        assert rec.got == []  # the loopback receiver was never reached
        first, second = _attempts(factory, ep_id)[:2]
        assert "1.1.1.1" in (first.error or "") and first.status_code is None, first.error
        assert "refused" in (second.error or "") and "127.0.0.1" in (second.error or "")
        assert answers[:2] == ["1.1.1.1", "127.0.0.1"]  # one lookup per attempt
    rec.stop()


def _tls_pair(tmp_path: Path, name: str) -> tuple[ssl.SSLContext, ssl.SSLContext]:
    """(server context with a certificate for `name`, client context trusting its CA)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    def cert(subject: str, key: Any, issuer: str, ca_key: Any, ca: bool) -> x509.Certificate:
        now = datetime.now(UTC)
        b = (
            x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, subject)]))
            .issuer_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, issuer)]))
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - timedelta(hours=1))
            .not_valid_after(now + timedelta(hours=1))
            .add_extension(x509.BasicConstraints(ca=ca, path_length=None), critical=True)
        )
        if not ca:
            b = b.add_extension(x509.SubjectAlternativeName([x509.DNSName(name)]), False)
        return b.sign(ca_key, hashes.SHA256())

    ca_key, key = ec.generate_private_key(ec.SECP256R1()), ec.generate_private_key(ec.SECP256R1())
    ca = cert("test CA", ca_key, "test CA", ca_key, True)
    leaf = cert(name, key, "test CA", ca_key, False)
    pem = serialization.Encoding.PEM
    (tmp_path / "leaf.pem").write_bytes(
        leaf.public_bytes(pem)
        + key.private_bytes(pem, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())
    )
    server = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    server.load_cert_chain(tmp_path / "leaf.pem")
    client = ssl.create_default_context(cadata=ca.public_bytes(pem).decode())
    return server, client


def test_pinning_keeps_host_header_sni_and_certificate_checks(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """https://hooks.test pinned to 127.0.0.1: the receiver sees SNI and Host hooks.test and
    the certificate is checked for hooks.test (a certificate for another name fails)."""
    real = socket.getaddrinfo

    def dns(host: Any, port: Any, *args: Any, **kw: Any) -> Any:
        return real(
            "127.0.0.1" if host in ("hooks.test", "other.test") else host, port, *args, **kw
        )

    monkeypatch.setattr(socket, "getaddrinfo", dns)
    server, client = _tls_pair(tmp_path, "hooks.test")
    sni: list[str | None] = []
    server.sni_callback = lambda _sock, name, _ctx: sni.append(name)  # type: ignore[assignment,misc]
    rec = Receiver(tls=server).start()
    try:
        body, headers = b'{"type":"t"}', {"webhook-id": "msg_1", "webhook-signature": "v1,x"}
        url = f"https://hooks.test:{rec.port}/hook"
        out = webhook_http.post(url, body, headers, 5.0, allow_private=True, ssl_context=client)
        assert out.status == 200 and out.error is None, out
        assert sni == ["hooks.test"] and rec.got[0]["host"] == f"hooks.test:{rec.port}"
        other = f"https://other.test:{rec.port}/hook"
        out = webhook_http.post(other, body, headers, 5.0, allow_private=True, ssl_context=client)
        assert out.status is None and "certificate" in (out.error or "").lower(), out
        assert len(rec.got) == 1
    finally:
        rec.stop()


def test_every_resolved_address_is_checked() -> None:
    """A public address next to a loopback one is refused."""
    why = netguard.why_refused("mixed.test", ["8.8.8.8", "127.0.0.1"])
    assert why is not None and "127.0.0.1" in why


# 6. the full IANA special-purpose registries

REFUSED = [
    "100.64.0.1",
    "100.100.100.200",
    "100.127.255.254",
    "192.0.0.1",
    "192.0.0.8",
    "192.0.0.9",
    "192.0.0.170",
    "198.18.0.1",
    "192.0.2.1",
    "198.51.100.7",
    "203.0.113.9",
    "192.88.99.1",
    "240.0.0.1",
    "255.255.255.255",
    "0.1.2.3",
    "224.0.0.251",
    "2002:7f00:1::",
    "2002:a9fe:a9fe::1",
    "2002:c0a8:101::1",
    "2002:6440:1::",
    "64:ff9b::7f00:1",
    "64:ff9b::a9fe:a9fe",
    "64:ff9b:1::a00:1",
    "2001::1",
    "2001:0:4136:e378:8000:63bf:3fff:fdd2",
    "::ffff:127.0.0.1",
    "::ffff:169.254.169.254",
    "::ffff:10.0.0.1",
    "::ffff:100.100.100.200",
    "::127.0.0.1",
    "::a9fe:a9fe",
    "::",
    "::1",
    "100::1",
    "2001:2::1",
    "2001:db8::1",
    "3fff::1",
    "5f00::1",
    "fc00::1",
    "fd12:3456::1",
    "fe80::1",
    "fec0::1",
    "ff02::1",
    "4000::1",
]
ALLOWED = [
    "8.8.8.8",
    "1.1.1.1",
    "93.184.216.34",
    "192.31.196.1",
    "2606:4700:4700::1111",
    "64:ff9b::808:808",
    "2002:808:808::1",
    "::ffff:8.8.8.8",
]


@pytest.mark.parametrize("addr", REFUSED)
def test_special_purpose_addresses_are_refused(addr: str) -> None:
    """Every special-purpose or wrapped non-public address is refused, naming why."""
    why = blocked_address(addr)
    assert why is not None and "RFC" in why, (addr, why)


@pytest.mark.parametrize("addr", ALLOWED)
def test_public_addresses_pass(addr: str) -> None:
    """Global unicast, and NAT64 / 6to4 / mapped forms of a public address, pass."""
    assert blocked_address(addr) is None


@pytest.mark.parametrize(
    "block",
    [b for b in netguard.BLOCKS if b.globally_reachable is not True],
    ids=lambda b: str(b.net),
)
def test_every_registry_block_that_is_not_global_is_refused(block: netguard.Block) -> None:
    """The first and last address of every non-global registry block are refused."""
    assert block.rfc.startswith("RFC ")
    for ip in (block.net.network_address, block.net.broadcast_address):
        assert netguard.why_blocked(ip) is not None, ip


def test_the_api_refuses_the_new_ranges(db_url: str, tmp_path: Path) -> None:
    """POST /webhooks with a cloud metadata address in 100.64/10 or a 6to4 loopback: 422."""
    with TestClient(create_app(make_settings(db_url, tmp_path, run_worker=False))) as c:
        for url in ("http://100.100.100.200/latest", "http://[2002:7f00:1::]/x"):
            r = c.post("/api/v1/webhooks", headers=ADMIN, json={"url": url, "event_types": ["*"]})
            assert r.status_code == 422, (url, r.text)
            assert r.json()["detail"][0]["loc"] == ["body", "url"]
            assert "RFC" in r.json()["detail"][0]["msg"]
