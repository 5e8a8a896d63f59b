"""The alarm-episode rule over plain values: every branch of `decide` and `fold`."""

from __future__ import annotations

from dataclasses import dataclass, replace
from datetime import UTC, datetime, timedelta
from typing import Any

from app.rules.episodes import (
    End,
    Episode,
    Open,
    Settings,
    TrackState,
    decide,
    fold,
    streak_key,
    timed_out,
)
from app.rules.kinds import ALARMING, AlarmKind, EndReason, Relation

T0 = datetime(2024, 1, 18, 1, 0, 0, tzinfo=UTC)
RULE = Settings(inertia=3, min_dwell_s=10.0, episode_timeout_s=300.0)


@dataclass
class Det:
    """A detection as the rule reads it."""

    captured_at: datetime
    relation: str = "cross_border"
    status: str = "located"
    mine_id: int | None = 5
    zone_id: int | None = None
    latitude: float | None = 28.1
    longitude: float | None = 115.2
    uncertainty: dict[str, Any] | None = None
    distance_m: float | None = 40.0


def at(s: float) -> datetime:
    """T0 + s seconds."""
    return T0 + timedelta(seconds=s)


def fresh() -> TrackState:
    """A track that has seen nothing yet."""
    return TrackState(last_seen_at=T0)


def run(dets: list[Det], settings: Settings = RULE, eps: list[Episode] | None = None) -> list:
    """Feed detections one by one; the decisions (episodes opened get ids 100, 101, …)."""
    track, episodes, out = fresh(), list(eps or []), []
    for det in dets:
        d = decide(track, episodes, det, settings)
        out.append(d)
        track = d.track
        ended = {e.episode_id for e in d.ends}
        episodes = [ep for ep in episodes if ep.id not in ended]
        if d.update is not None:
            episodes = [fold(ep, det) if ep.id == d.update else ep for ep in episodes]
        if d.open is not None:
            ep = Episode(
                100 + len(out), d.open.kind, d.open.mine_id, d.open.zone_id, det.captured_at
            )
            episodes.append(fold(ep, det))
    return out


def test_vocabulary_alarming_kinds_are_relations() -> None:
    # every kind but camera_fault (raised by the camera checks) is a detection's relation
    assert {k.value for k in AlarmKind} - {r.value for r in Relation} == {"camera_fault"}
    assert {
        "cross_border",
        "illegal_mining",
        "expired_licence",
        "restricted_zone",
        "near_boundary",
        "below_floor",
        "above_ceiling",
    } == ALARMING


def test_opens_only_after_inertia_and_dwell() -> None:
    ds = run([Det(at(0)), Det(at(5)), Det(at(10)), Det(at(15))])
    assert [d.open is not None for d in ds] == [False, False, True, False]
    assert ds[2].open == Open("cross_border", 5, None, at(0))  # the streak's first detection
    assert ds[3].update == 103  # the next one folds into the open episode
    assert [d.track.streak_count for d in ds] == [1, 2, 3, 4]


def test_inertia_reached_but_dwell_not_held_waits() -> None:
    ds = run([Det(at(0)), Det(at(1)), Det(at(2)), Det(at(9.9)), Det(at(10))])
    assert [d.open is not None for d in ds] == [False, False, False, False, True]


def test_dwell_held_but_inertia_not_reached_waits() -> None:
    ds = run([Det(at(0)), Det(at(60))])
    assert all(d.open is None for d in ds)


def test_mine_settings_win_where_set() -> None:
    own = RULE.for_mine(1, None)
    assert (own.inertia, own.min_dwell_s, own.episode_timeout_s) == (1, 10.0, 300.0)
    assert RULE.for_mine(None, 0.0).min_dwell_s == 0.0  # zero is a setting, not "unset"
    assert run([Det(at(0))], RULE.for_mine(1, 0.0))[0].open is not None
    assert run([Det(at(0))], RULE)[0].open is None


def test_uncertain_and_unlocated_break_the_streak_but_end_nothing() -> None:
    for breaker in (
        Det(at(6), relation="uncertain"),
        Det(at(6), relation="unlocated", status="unlocated", latitude=None),
    ):
        ds = run([Det(at(0)), Det(at(5)), breaker, Det(at(11)), Det(at(16)), Det(at(21))])
        assert ds[2].track.streak_count == 0 and ds[2].track.streak_key is None
        assert [d.open is not None for d in ds] == [False] * 5 + [True]
        assert ds[5].open is not None and ds[5].open.streak_started_at == at(11)
    ep = Episode(7, "cross_border", 5, None, at(0))
    for breaker in (
        Det(at(6), relation="uncertain"),
        Det(at(6), relation="unlocated", status="unlocated", latitude=None),
    ):
        d = decide(fresh(), [ep], breaker, RULE)
        assert d.ends == () and d.update is None  # the episode goes on


def test_back_inside_ends_the_episode() -> None:
    ep = Episode(7, "cross_border", 5, None, at(0))
    d = decide(fresh(), [ep], Det(at(20), relation="inside"), RULE)
    assert d.ends == (End(7, at(20), EndReason.BACK_INSIDE.value),)
    d = decide(fresh(), [ep], Det(at(20), relation="ignored"), RULE)
    assert d.ends[0].reason == "back_inside"


def test_a_different_alarming_relation_ends_and_restarts_the_streak() -> None:
    ep = Episode(7, "near_boundary", 5, None, at(0))
    d = decide(
        replace(fresh(), streak_key=streak_key("near_boundary", 5, None), streak_count=9),
        [ep],
        Det(at(20), relation="cross_border"),
        RULE,
    )
    assert d.ends == (End(7, at(20), "cross_border"),)
    assert (d.track.streak_count, d.track.streak_started_at) == (1, at(20))
    assert d.open is None and d.update is None
    # the same kind at another mine is another episode
    d = decide(fresh(), [Episode(8, "cross_border", 6, None, at(0))], Det(at(20)), RULE)
    assert d.ends == (End(8, at(20), "cross_border"),)


def test_unseen_for_the_timeout_ends_at_last_seen_plus_timeout() -> None:
    ep = Episode(7, "cross_border", 5, None, at(0))
    d = decide(fresh(), [ep], Det(at(300.5)), RULE)
    assert d.ends == (End(7, at(300), "unseen"),)
    assert d.update is None  # a new episode must build its own streak
    assert decide(fresh(), [ep], Det(at(300)), RULE).update == 7  # exactly the timeout: lasts
    assert timed_out(at(0), at(299), 300) is None


def test_fold_keeps_the_newest_position_and_the_furthest_outside() -> None:
    ep = Episode(
        7,
        "cross_border",
        5,
        None,
        at(10),
        detection_count=3,
        latitude=1.0,
        longitude=2.0,
        max_distance_outside_m=50.0,
    )
    newer = fold(ep, Det(at(20), latitude=3.0, longitude=4.0, distance_m=30.0))
    assert (newer.last_seen_at, newer.latitude, newer.longitude) == (at(20), 3.0, 4.0)
    assert (newer.detection_count, newer.max_distance_outside_m) == (4, 50.0)
    further = fold(ep, Det(at(20), distance_m=80.0))
    assert further.max_distance_outside_m == 80.0
    inside = fold(replace(ep, max_distance_outside_m=None), Det(at(20), distance_m=-5.0))
    assert inside.max_distance_outside_m is None


def test_out_of_order_detection_counts_but_moves_nothing_back() -> None:
    track = replace(
        fresh(), last_seen_at=at(100), detection_count=4, last_latitude=1.0, last_longitude=2.0
    )
    d = decide(track, [], Det(at(50), latitude=9.0, longitude=9.0), RULE)
    assert d.track.last_seen_at == at(100)
    assert (d.track.last_latitude, d.track.last_longitude) == (1.0, 2.0)
    assert d.track.detection_count == 5
    ep = Episode(7, "cross_border", 5, None, at(100), latitude=1.0, longitude=2.0)
    late = fold(ep, Det(at(50), latitude=9.0))
    assert (late.last_seen_at, late.latitude, late.detection_count) == (at(100), 1.0, 1)
    # an old detection is not "unseen for the timeout" of an episode seen later
    assert decide(track, [ep], Det(at(50)), RULE).update == 7


def test_first_detection_sets_the_track_even_if_older_than_its_creation() -> None:
    d = decide(replace(fresh(), last_seen_at=at(100)), [], Det(at(50)), RULE)
    assert d.track.last_seen_at == at(50) and d.track.last_latitude == 28.1


def test_streak_running_backwards_never_satisfies_a_positive_dwell() -> None:
    # a clock that jumped ahead, then came back: later detections are older than the first
    ds = run([Det(at(1000)), Det(at(0)), Det(at(5)), Det(at(10)), Det(at(500))])
    assert all(d.open is None for d in ds)
    assert ds[-1].track.streak_count == 5 and ds[-1].track.last_seen_at == at(1000)
    # the clock back in order after the jump: dwell counts from the streak's start
    ds = run([Det(at(1000)), Det(at(1005)), Det(at(1010))])
    assert ds[2].open is not None


def test_duplicate_timestamps_count_but_hold_no_dwell() -> None:
    ds = run([Det(at(0)), Det(at(0)), Det(at(0)), Det(at(0))])
    assert [d.track.streak_count for d in ds] == [1, 2, 3, 4]
    assert all(d.open is None for d in ds)
    assert run([Det(at(0))] * 3, replace(RULE, min_dwell_s=0.0))[2].open is not None


def test_restricted_zone_episode_is_keyed_by_zone() -> None:
    z = dict(relation="restricted_zone", mine_id=None)
    ds = run([Det(at(0), zone_id=1, **z), Det(at(5), zone_id=1, **z), Det(at(10), zone_id=2, **z)])
    assert ds[2].track.streak_count == 1  # another zone restarts the streak
    assert streak_key("restricted_zone", None, 2) == "restricted_zone::2"


def test_the_rule_is_pure() -> None:
    track, ep = fresh(), Episode(7, "cross_border", 5, None, at(0))
    before = (track, ep)
    decide(track, [ep], Det(at(400)), RULE)
    assert (track, ep) == before  # frozen inputs, a new state out
