"""The incident rule over plain values: grouping, levels, escalation."""

from __future__ import annotations

from dataclasses import replace
from datetime import UTC, datetime, timedelta

from app.rules import incidents as r

T0 = datetime(2026, 12, 1, 8, 0, tzinfo=UTC)
S = r.Settings(gap_s=900.0, escalate_m=50.0)


def ep(
    kind: str = "cross_border",
    at_s: float = 0.0,
    track: int = 1,
    d: float | None = 10.0,
    mine: int | None = 5,
    cam: int = 1,
) -> r.EpisodeFacts:
    return r.EpisodeFacts(kind, mine, None, cam, track, T0 + timedelta(seconds=at_s), d)


def test_a_cross_border_episode_opens_an_alerting_violation() -> None:
    out = r.opened(1, ep())
    assert out.alert and not out.escalated
    assert out.incident.level == "violation" and out.incident.status == "open"
    assert out.incident.alerted_distance_m == 10.0
    assert r.needs_action(out.incident.status, out.incident.level)


def test_near_boundary_alone_is_a_warning_that_does_not_alert() -> None:
    out = r.opened(1, ep("near_boundary", d=-20.0))
    assert not out.alert and out.incident.level == "warning"
    assert out.incident.max_distance_outside_m is None
    assert not r.needs_action(out.incident.status, out.incident.level)


def test_warning_escalates_to_violation_once() -> None:
    inc = r.opened(1, ep("near_boundary", d=-5.0)).incident
    up = r.seen(inc, ep("cross_border", at_s=60, d=3.0), S)
    assert up.alert and up.escalated and up.incident.level == "violation"
    again = r.seen(up.incident, ep("cross_border", at_s=90, d=20.0), S)
    assert not again.alert  # 20 m is not 50 m beyond the 3 m alerted


def test_an_acknowledged_incident_reopens_only_when_it_gets_worse() -> None:
    inc = replace(r.opened(1, ep(d=10.0)).incident, status="acknowledged")
    same = r.seen(inc, ep(at_s=400, d=40.0), S)
    assert not same.alert and same.incident.status == "acknowledged"
    assert same.incident.max_distance_outside_m == 40.0
    worse = r.seen(same.incident, ep(at_s=500, d=61.0), S)
    assert worse.alert and worse.incident.status == "open"
    assert worse.incident.alerted_distance_m == 61.0


def test_episodes_group_by_track_or_by_mine_within_the_gap() -> None:
    inc = r.opened(7, ep(at_s=0)).incident
    # another excursion of the same machine, much later, still joins its unresolved incident
    assert r.place([inc], ep("near_boundary", at_s=5000), S) == inc
    # another machine at the same mine within the gap joins; after the gap it does not
    assert r.place([inc], ep(at_s=800, track=2), S) == inc
    assert r.place([inc], ep(at_s=901, track=2), S) is None
    # other mine, other family, resolved: never
    assert r.place([inc], ep(mine=6), S) is None
    assert r.place([inc], ep("expired_licence"), S) is None
    assert r.place([replace(inc, status="resolved")], ep(at_s=10), S) is None


def test_mine_less_episodes_group_per_camera() -> None:
    inc = r.opened(3, ep("illegal_mining", mine=None, cam=1)).incident
    assert r.place([inc], ep("illegal_mining", at_s=60, track=9, mine=None, cam=1), S) == inc
    assert r.place([inc], ep("illegal_mining", at_s=60, track=9, mine=None, cam=2), S) is None


def test_the_same_track_wins_over_a_later_incident() -> None:
    mine = r.opened(1, ep(track=1)).incident
    other = replace(
        r.opened(2, ep(track=2, at_s=100)).incident, last_seen_at=T0 + timedelta(seconds=200)
    )
    assert r.place([mine, other], ep(track=1, at_s=300), S) == mine
    assert r.place([mine, other], ep(track=3, at_s=300), S) == other
