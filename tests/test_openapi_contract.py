"""/openapi.json describes every JSON answer (DESIGN.md §1), with one name per meaning
(DESIGN.md §9); the answers sent without re-validation hold to their declared models."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient
from pydantic import BaseModel

from app.api.alarms import AlarmFeature, AlarmFeatureCollection, AlarmProperties
from app.api.detections import BatchOut, DetectionResult
from app.api.schemas import Uncertainty
from app.geo.raycast import STATUS_NAMES
from app.main import create_app
from app.rules.kinds import (
    WEBHOOK_EVENTS,
    AlarmKind,
    AlarmStatus,
    Disposition,
    Relation,
    vocabulary,
)
from tests.conftest import ADMIN, make_settings
from tests.ingest_helpers import batch, box, fast_alarms, make_site, t0

JSON_TYPES = ("application/json", "application/geo+json")
# the keys of one POST /detections result and of the batch answer (DESIGN.md §9)
RESULT_KEYS = {
    "id",
    "index",
    "class",
    "status",
    "reason",
    "latitude",
    "longitude",
    "height_m",
    "range_m",
    "relation",
    "mine_id",
    "zone_id",
    "boundary_distance_m",
    "distance_to_boundary_m",
    "uncertainty",
    "p_outside",
    "track_id",
    "site_track_id",
    "position_source",
    "single_position",
    "fusion",
    "alarm_id",
    "plausibility",
    "physics",
}
BATCH_KEYS = {"camera_id", "captured_at", "detections"}


@pytest.fixture(scope="module")
def spec(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The OpenAPI document of an app (no database is touched to build it)."""
    tmp = tmp_path_factory.mktemp("openapi")
    app = create_app(make_settings(f"sqlite:///{tmp / 'pitwatch.db'}", tmp))
    r = TestClient(app).get("/openapi.json")  # no lifespan: no worker, no migration
    assert r.status_code == 200
    return r.json()  # type: ignore[no-any-return]


def _answers(spec: dict[str, Any]) -> Iterator[tuple[str, str, dict[str, Any]]]:
    """(route, media type, schema) of every 2xx JSON answer."""
    for path, ops in spec["paths"].items():
        for method, op in ops.items():
            for code, resp in op.get("responses", {}).items():
                for media, content in resp.get("content", {}).items():
                    if code.startswith("2") and media in JSON_TYPES:
                        yield f"{method.upper()} {path} {code}", media, content.get("schema", {})


def _ref(spec: dict[str, Any], schema: dict[str, Any]) -> dict[str, Any]:
    """The component a `$ref` names."""
    name = schema["$ref"].rsplit("/", 1)[-1]
    return spec["components"]["schemas"][name]  # type: ignore[no-any-return]


def _answer(spec: dict[str, Any], method: str, path: str, code: str = "200") -> dict[str, Any]:
    """The component schema of a route's answer."""
    content = spec["paths"][f"/api/v1{path}"][method]["responses"][code]["content"]
    return _ref(spec, next(iter(content.values()))["schema"])


def _prop(spec: dict[str, Any], schema: dict[str, Any], name: str) -> dict[str, Any]:
    """A property of an object schema, through `$ref`, arrays and `anyOf` with null."""
    prop: dict[str, Any] = schema["properties"][name]
    while True:
        if "$ref" in prop:
            prop = _ref(spec, prop)
        elif prop.get("type") == "array":
            prop = prop["items"]
        elif "anyOf" in prop:
            prop = next(p for p in prop["anyOf"] if p.get("type") != "null")
        else:
            return prop


def test_every_json_answer_declares_its_model(spec: dict[str, Any]) -> None:
    """Each 2xx JSON answer is a named model (a `$ref`, or an array of them), never `{}` or
    a bare object: a route without `response_model` fails here."""
    answers = list(_answers(spec))
    assert len(answers) > 60
    bare = [
        f"{route} ({media}): {schema or '{}'}"
        for route, media, schema in answers
        if "$ref" not in schema and "$ref" not in schema.get("items", {})
    ]
    assert not bare, "JSON answers without a response model:\n" + "\n".join(bare)
    assert ("GET /api/v1/alarms/export.geojson 200", "application/geo+json") in {
        (r, m) for r, m, _ in answers
    }


def test_model_names_are_unique(spec: dict[str, Any]) -> None:
    """Two models of one name get module-qualified component names: rename one."""
    qualified = [n for n in spec["components"]["schemas"] if n.startswith("app__")]
    assert not qualified


def test_one_name_per_meaning(spec: dict[str, Any]) -> None:
    """range_m / ground_distance_m / boundary_distance_m, old names marked deprecated."""
    point = _prop(spec, _answer(spec, "post", "/cameras/{camera_id}/locate"), "results")
    assert {"range_m", "ground_distance_m", "distance_m"} <= set(point["properties"])
    assert point["properties"]["distance_m"].get("deprecated") is True
    assert "ground_distance_m" in point["properties"]["distance_m"]["description"]

    stored = _prop(spec, _answer(spec, "get", "/detections"), "items")
    assert {"boundary_distance_m", "distance_m", "class"} <= set(stored["properties"])
    assert stored["properties"]["distance_m"].get("deprecated") is True
    detail = _prop(spec, _answer(spec, "get", "/alarms/{alarm_id}"), "detections")
    assert detail == stored

    answer = _answer(spec, "post", "/detections", "201")
    assert set(answer["properties"]) == BATCH_KEYS
    result = _prop(spec, answer, "detections")
    assert set(result["properties"]) == RESULT_KEYS
    assert result["properties"]["distance_to_boundary_m"].get("deprecated") is True
    assert not result["properties"]["boundary_distance_m"].get("deprecated")


def test_vocabulary_fields_are_enums_of_kinds(spec: dict[str, Any]) -> None:
    """Relations, alarm kinds, statuses, dispositions and webhook events are the
    vocabulary's own values."""
    alarm = _prop(spec, _answer(spec, "get", "/alarms"), "items")
    assert set(_prop(spec, alarm, "kind")["enum"]) == set(AlarmKind)
    assert set(_prop(spec, alarm, "status")["enum"]) == set(AlarmStatus)
    assert set(_prop(spec, alarm, "disposition")["enum"]) == set(Disposition)
    stored = _prop(spec, _answer(spec, "get", "/detections"), "items")
    assert set(_prop(spec, stored, "relation")["enum"]) == set(Relation)
    point = _prop(spec, _answer(spec, "post", "/cameras/{camera_id}/locate"), "results")
    assert set(_prop(spec, point, "status")["enum"]) == set(STATUS_NAMES)
    webhook = _prop(spec, _answer(spec, "get", "/webhooks"), "items")
    assert set(_prop(spec, webhook, "event_types")["enum"]) == {*WEBHOOK_EVENTS, "*"}
    vocab = _answer(spec, "get", "/vocabulary")
    assert {"relations", "alarm_kinds", "webhook_events"} <= set(vocab["properties"])


def _names(model: type[BaseModel]) -> set[str]:
    """The JSON keys of a model."""
    return {f.serialization_alias or f.alias or n for n, f in model.model_fields.items()}


def test_sent_answers_hold_to_their_models(client: TestClient) -> None:
    """POST /detections and the GeoJSON export are sent as built (not re-validated):
    real answers carry exactly their models' keys and validate against them."""
    s = make_site(client)
    fast_alarms(client, s.mine_id)
    objs = [
        {"class": "excavator", "bbox": box(s.px["cross"]), "track_id": "c1"},
        {"class": "excavator", "bbox": box(s.px["inside"]), "track_id": "i1"},
    ]
    r = client.post("/api/v1/detections", headers=ADMIN, json=batch(s, objs, t0()))
    assert r.status_code == 201, r.text
    body = r.json()
    BatchOut.model_validate(body)
    assert set(body) == _names(BatchOut) == BATCH_KEYS
    for d in body["detections"]:
        assert set(d) == _names(DetectionResult) == RESULT_KEYS
        assert set(d["uncertainty"]) == _names(Uncertainty)
        assert d["boundary_distance_m"] == d["distance_to_boundary_m"] is not None
    cross = body["detections"][0]
    assert cross["relation"] == "cross_border" and cross["alarm_id"] is not None
    assert 350 < cross["boundary_distance_m"] < 420 and cross["range_m"] > 1000

    r = client.get("/api/v1/alarms/export.geojson", headers=ADMIN)
    assert r.status_code == 200 and r.headers["content-type"] == "application/geo+json"
    fc = r.json()
    AlarmFeatureCollection.model_validate(fc)
    assert set(fc) == _names(AlarmFeatureCollection) and len(fc["features"]) == 1
    feature = fc["features"][0]
    assert set(feature) == _names(AlarmFeature)
    assert set(feature["properties"]) == _names(AlarmProperties)
    assert feature["id"] == cross["alarm_id"]


def test_stored_detections_carry_both_names(client: TestClient) -> None:
    """GET /detections and an alarm's detections: boundary_distance_m, and distance_m as
    its deprecated alias with the same value."""
    s = make_site(client)
    fast_alarms(client, s.mine_id)
    obj = {"class": "excavator", "bbox": box(s.px["cross"]), "track_id": "c2"}
    posted = client.post("/api/v1/detections", headers=ADMIN, json=batch(s, [obj], t0()))
    sent = posted.json()["detections"][0]
    items = client.get("/api/v1/detections", headers=ADMIN).json()["items"]
    alarm = client.get(f"/api/v1/alarms/{sent['alarm_id']}", headers=ADMIN).json()
    for d in (items[0], alarm["detections"][0]):
        assert d["id"] == sent["id"] and d["class"] == "excavator"
        assert d["boundary_distance_m"] == d["distance_m"] == sent["boundary_distance_m"]


def test_vocabulary_is_served_to_readers(client: TestClient) -> None:
    """GET /vocabulary answers the rules' terms with labels, to any `read` key."""
    r = client.post("/api/v1/api-keys", headers=ADMIN, json={"name": "r", "scopes": ["read"]})
    reader = {"Authorization": f"Bearer {r.json()['key']}"}
    got = client.get("/api/v1/vocabulary", headers=reader)
    assert got.status_code == 200 and got.json() == vocabulary()
    kinds = {t["value"]: t["label"] for t in got.json()["alarm_kinds"]}
    assert set(kinds) == set(AlarmKind) and all(kinds.values())
    assert client.get("/api/v1/vocabulary").status_code == 401
