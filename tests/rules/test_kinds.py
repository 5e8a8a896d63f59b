"""The vocabulary is declared once: every Literal and label agrees with its enum."""

from __future__ import annotations

from typing import get_args

from app.rules import kinds


def test_each_literal_type_spells_exactly_its_enum() -> None:
    pairs = [
        (kinds.RelationName, kinds.Relation),
        (kinds.DetectionStatusName, kinds.DetectionStatus),
        (kinds.AlarmKindName, kinds.AlarmKind),
        (kinds.AlarmStatusName, kinds.AlarmStatus),
        (kinds.DispositionName, kinds.Disposition),
        (kinds.LevelName, kinds.Level),
    ]
    for lit, enum in pairs:
        assert list(get_args(lit)) == [m.value for m in enum], enum.__name__
    assert set(get_args(kinds.WebhookEventName)) == set(kinds.WEBHOOK_EVENTS)
    assert set(kinds.WEBHOOK_EVENTS) <= {e.value for e in kinds.EventType}


def test_vocabulary_lists_every_term_with_a_label() -> None:
    v = kinds.vocabulary()
    assert [t["value"] for t in v["relations"]] == [r.value for r in kinds.Relation]
    assert [t["value"] for t in v["alarm_kinds"]] == sorted(
        {*kinds.ALARMING, "camera_fault"}, key=list(kinds.AlarmKind).index
    )
    for group in ("relations", "alarm_statuses", "dispositions", "end_reasons", "incident_levels"):
        for t in v[group]:
            assert t["label"] and t["label"] == kinds.LABELS[t["value"]], t
    assert all(isinstance(t["value"], str) and type(t["value"]) is str for t in v["relations"])
