"""Notification mails, built whole from plain values (no I/O): subject in Chinese and English,
a plain-text body with an HTML alternative whose evidence crops are inline `cid:` parts, the
incident links, and one-click unsubscribe (RFC 8058)."""

from __future__ import annotations

import html
from dataclasses import dataclass, field
from datetime import datetime
from email.headerregistry import Address
from email.message import EmailMessage
from email.utils import format_datetime, parseaddr


@dataclass(frozen=True)
class MailItem:
    """One incident as a mail shows it."""

    incident_id: int
    kind: str  # the code
    kind_zh: str
    kind_en: str
    level_zh: str
    level_en: str
    status: str
    mine: str  # name and licence number, or ""
    cameras: str
    opened_at: str
    distance_m: float | None
    link: str
    crop_jpeg: bytes | None = field(default=None, repr=False)


@dataclass(frozen=True)
class MailHead:
    """Who sends to whom, the message's stable id and its unsubscribe link."""

    msg_id: str
    sender: str
    to: str
    unsubscribe_url: str
    dashboard_url: str
    sent_at: datetime
    more: int = 0  # a digest's incidents not listed (beyond its limit)


def _domain(sender: str) -> str:
    """The domain for Message-ID and Content-ID values (the From address's)."""
    addr = parseaddr(sender)[1]
    return addr.rsplit("@", 1)[1] if "@" in addr else "pitwatch.invalid"


def subject(event_type: str, items: list[MailItem], more: int = 0) -> str:
    """The subject line: Chinese, then English, with the kind and the mine (one line)."""
    return " ".join(_subject(event_type, items, more).split())


def _subject(event_type: str, items: list[MailItem], more: int) -> str:
    if event_type == "digest":
        n = len(items) + more
        return f"[PitWatch] 事件汇总：{n} 起新事件 / Digest: {n} new incident{'s' * (n != 1)}"
    i = items[0]
    verb_zh, verb_en = ("事件升级", "escalated") if event_type.endswith("escalated") else ("", "")
    where = f" — {i.mine}" if i.mine else ""
    zh = f"{i.kind_zh}{verb_zh}"
    en = f"{i.kind_en} {verb_en}".strip()
    return f"[PitWatch] {zh} / {en}{where} (#{i.incident_id})"


def _dist(d: float | None) -> str:
    return "" if d is None else f"{d:.0f} m"


def _text(event_type: str, items: list[MailItem], head: MailHead) -> str:
    """The plain-text body."""
    lines = [subject(event_type, items, head.more), ""]
    for i in items:
        lines += [
            f"#{i.incident_id}  {i.kind_zh} / {i.kind_en}  ({i.level_zh} / {i.level_en})",
            f"  矿山 Mine: {i.mine or '-'}",
            f"  摄像机 Cameras: {i.cameras or '-'}",
            f"  开始 Opened: {i.opened_at}",
            f"  越界距离 Outside by: {_dist(i.distance_m) or '-'}",
            f"  查看 Open: {i.link}",
            "",
        ]
    if head.more:
        lines += [f"……另有 {head.more} 起 / and {head.more} more: {head.dashboard_url}", ""]
    lines += [
        f"控制台 Dashboard: {head.dashboard_url}",
        f"退订 Unsubscribe: {head.unsubscribe_url}",
    ]
    return "\n".join(lines) + "\n"


def _html(event_type: str, items: list[MailItem], head: MailHead, cids: dict[int, str]) -> str:
    """The HTML body; every value escaped."""
    e = html.escape
    rows = []
    for i in items:
        img = (
            f'<p><img src="cid:{e(cids[i.incident_id])}" alt="evidence #{i.incident_id}" '
            'style="max-width:480px;border:1px solid #999"></p>'
            if i.incident_id in cids
            else ""
        )
        rows.append(
            f'<div style="margin:0 0 18px 0">'
            f'<h3 style="margin:0 0 4px 0"><a href="{e(i.link)}">#{i.incident_id}</a> '
            f"{e(i.kind_zh)} / {e(i.kind_en)} <small>({e(i.level_zh)} / {e(i.level_en)})"
            f"</small></h3>"
            '<table style="border-collapse:collapse">'
            f"<tr><td>矿山 Mine</td><td>{e(i.mine or '-')}</td></tr>"
            f"<tr><td>摄像机 Cameras</td><td>{e(i.cameras or '-')}</td></tr>"
            f"<tr><td>开始 Opened</td><td>{e(i.opened_at)}</td></tr>"
            f"<tr><td>越界距离 Outside by</td><td>{e(_dist(i.distance_m) or '-')}</td></tr>"
            f"</table>{img}"
            f'<p><a href="{e(i.link)}">查看事件 Open the incident</a></p></div>'
        )
    if head.more:
        rows.append(
            f"<p>……另有 {head.more} 起 / and {head.more} more: "
            f'<a href="{e(head.dashboard_url)}">PitWatch 控制台 dashboard</a></p>'
        )
    title = e(subject(event_type, items, head.more))
    return (
        '<!DOCTYPE html><html><head><meta charset="utf-8">'
        f"<title>{title}</title></head>"
        '<body style="font-family:sans-serif">'
        f"<h2>{title}</h2>{''.join(rows)}"
        '<hr><p style="font-size:small;color:#555">'
        f'<a href="{e(head.dashboard_url)}">PitWatch 控制台 dashboard</a> · '
        f'<a href="{e(head.unsubscribe_url)}">退订 Unsubscribe</a></p></body></html>'
    )


def compose(event_type: str, items: list[MailItem], head: MailHead) -> EmailMessage:
    """The whole message: multipart/alternative of text and (multipart/related) HTML with
    the evidence crops; Message-ID derived from the outbox message, so a resend is known."""
    domain = _domain(head.sender)
    msg = EmailMessage()
    msg["Subject"] = subject(event_type, items, head.more)
    msg["From"] = head.sender
    name, addr = parseaddr(head.to)
    msg["To"] = Address(display_name=name, addr_spec=addr) if name else addr
    msg["Date"] = format_datetime(head.sent_at)
    msg["Message-ID"] = f"<{head.msg_id}@{domain}>"
    msg["List-Unsubscribe"] = f"<{head.unsubscribe_url}>"
    msg["List-Unsubscribe-Post"] = "List-Unsubscribe=One-Click"
    msg["Auto-Submitted"] = "auto-generated"
    msg["X-PitWatch-Event"] = event_type
    cids = {
        i.incident_id: f"evidence-{i.incident_id}.{head.msg_id}@{domain}"
        for i in items
        if i.crop_jpeg
    }
    msg.set_content(_text(event_type, items, head))
    msg.add_alternative(_html(event_type, items, head, cids), subtype="html")
    html_part = msg.get_payload()[1]  # type: ignore[index]
    for i in items:
        if i.crop_jpeg and i.incident_id in cids:
            html_part.add_related(
                i.crop_jpeg,
                maintype="image",
                subtype="jpeg",
                cid=f"<{cids[i.incident_id]}>",
                filename=f"incident-{i.incident_id}.jpg",
                disposition="inline",
            )
    return msg
