"""Licences with elevation limits (issue 19) through the API: validation, per-part ranges,
the datum note, and the import of the ranges licence tables print."""

from __future__ import annotations

import io
import json

import pytest
from fastapi.testclient import TestClient

from app.rules.elevations import DATUM_NOTE_1985
from app.services.import_elevations import split_preamble
from tests.conftest import ADMIN

SQ = [[114.30, 25.80], [114.306, 25.80], [114.306, 25.804], [114.30, 25.804], [114.30, 25.80]]
SQ2 = [[x + 0.01, y] for x, y in SQ]
POLY = {"type": "Polygon", "coordinates": [SQ]}
MULTI = {"type": "MultiPolygon", "coordinates": [[SQ], [SQ2]]}


def _mine(area: dict = POLY, **kw: object) -> dict:
    return {"name": "Pit", "licence_no": "C-1", "licensed_area": area, **kw}


def _post(client: TestClient, body: dict):  # type: ignore[no-untyped-def]
    return client.post("/api/v1/mines", headers=ADMIN, json=body)


def _loc(r) -> list:  # type: ignore[no-untyped-def]
    assert r.status_code == 422, r.text
    return r.json()["detail"][0]["loc"]


def test_range_datum_note_and_get(client: TestClient) -> None:
    r = _post(
        client,
        _mine(min_elevation_m=180, max_elevation_m=320, vertical_datum="1985国家高程基准"),
    )
    assert r.status_code == 201, r.text
    m = r.json()
    assert (m["min_elevation_m"], m["max_elevation_m"]) == (180.0, 320.0)
    assert m["vertical_datum"] == "1985国家高程基准"
    assert m["vertical_datum_note"] == DATUM_NOTE_1985
    assert m["part_elevations"] is None
    listed = client.get("/api/v1/mines", headers=ADMIN).json()["items"][0]
    assert listed["min_elevation_m"] == 180.0 and listed["vertical_datum_note"] == DATUM_NOTE_1985
    # another datum is recorded as given, without a note; nothing is converted
    r = client.put(f"/api/v1/mines/{m['id']}", headers=ADMIN, json={"vertical_datum": "EGM2008"})
    assert r.json()["vertical_datum_note"] is None and r.json()["min_elevation_m"] == 180.0
    # PUT changes one bound; the pair is checked with the stored other
    r = client.put(f"/api/v1/mines/{m['id']}", headers=ADMIN, json={"min_elevation_m": 400})
    assert _loc(r) == ["body", "min_elevation_m"]
    r = client.put(f"/api/v1/mines/{m['id']}", headers=ADMIN, json={"max_elevation_m": None})
    assert r.status_code == 200 and r.json()["max_elevation_m"] is None
    assert r.json()["min_elevation_m"] == 180.0


def test_validation_names_the_field(client: TestClient) -> None:
    assert _loc(_post(client, _mine(min_elevation_m=320, max_elevation_m=180))) == [
        "body",
        "min_elevation_m",
    ]
    assert _loc(_post(client, _mine(min_elevation_m=200, max_elevation_m=200)))[-1] in (
        "min_elevation_m",
        "max_elevation_m",
    )
    body = json.dumps(_mine()).replace('"licensed_area"', '"max_elevation_m": NaN, "licensed_area"')
    r = client.post(
        "/api/v1/mines", headers={**ADMIN, "Content-Type": "application/json"}, content=body
    )
    assert "max_elevation_m" in _loc(r)
    assert "max_elevation_m" in _loc(_post(client, _mine(max_elevation_m="high")))
    assert "vertical_datum" in _loc(_post(client, _mine(vertical_datum="x" * 121)))
    # a Polygon has one part
    r = _post(client, _mine(part_elevations=[None, None]))
    assert (
        _loc(r) == ["body", "part_elevations"] and "1 polygon part" in r.json()["detail"][0]["msg"]
    )
    r = _post(client, _mine(part_elevations=[{"min_elevation_m": 5, "max_elevation_m": 1}]))
    assert _loc(r) == ["body", "part_elevations", 0, "min_elevation_m"]
    # a part's own floor above the mine's ceiling
    r = _post(client, _mine(max_elevation_m=100, part_elevations=[{"min_elevation_m": 150}]))
    assert _loc(r) == ["body", "part_elevations", 0]
    assert "part_elevations" in _loc(_post(client, _mine(part_elevations=[{"floor": 1}])))
    assert client.get("/api/v1/mines", headers=ADMIN).json()["items"] == []


def test_part_elevations_per_multipolygon_part(client: TestClient) -> None:
    parts = [None, {"min_elevation_m": 150.0, "max_elevation_m": 260.0}]
    r = _post(client, _mine(MULTI, min_elevation_m=180, max_elevation_m=320, part_elevations=parts))
    assert r.status_code == 201, r.text
    m = r.json()
    assert m["part_elevations"] == parts
    assert _loc(
        _post(client, {**_mine(MULTI), "licence_no": "C-2", "part_elevations": [None]})
    ) == [
        "body",
        "part_elevations",
    ]
    # a new area with another part count needs new part_elevations
    r = client.put(f"/api/v1/mines/{m['id']}", headers=ADMIN, json={"licensed_area": POLY})
    assert _loc(r) == ["body", "part_elevations"]
    r = client.put(
        f"/api/v1/mines/{m['id']}",
        headers=ADMIN,
        json={"licensed_area": POLY, "part_elevations": [{"min_elevation_m": 200.0}]},
    )
    assert r.status_code == 200, r.text
    assert r.json()["part_elevations"] == [{"min_elevation_m": 200.0, "max_elevation_m": None}]


def _import(client: TestClient, text: str, name: str = "c.csv"):  # type: ignore[no-untyped-def]
    return client.post(
        "/api/v1/mines/import",
        headers=ADMIN,
        files={"file": (name, io.BytesIO(text.encode()), "text/csv")},
    )


def _corners(mine: str, part: int, x0: float, extra: str = "") -> list[str]:
    pts = [(x0, 25.80), (x0 + 0.006, 25.80), (x0 + 0.006, 25.804), (x0, 25.804)]
    return [f"{mine},{part},0,{i},{x},{y}{extra}" for i, (x, y) in enumerate(pts)]


@pytest.mark.parametrize(
    "spelling", ["+320m至+180m", "+320～+180米", "320-180", "标高 +320 m 至 +180 m"]
)
def test_csv_elevation_column(client: TestClient, spelling: str) -> None:
    rows = _corners("Pit", 1, 114.30, f",{spelling}")
    r = _import(client, "\n".join(["mine,part,ring,point,x,y,开采标高", *rows]))
    assert r.status_code == 201, r.text
    m = r.json()["items"][0]
    assert (m["min_elevation_m"], m["max_elevation_m"]) == (180.0, 320.0)
    assert m["part_elevations"] is None


def test_csv_preamble_per_block_and_datum(client: TestClient) -> None:
    text = "\n".join(
        [
            "开采标高：+320m至+180m",
            "2号区块 开采标高：+300～+150米",
            "高程基准：1985国家高程基准",
            "mine,区块,ring,point,x,y",
            *_corners("Pit", 1, 114.30),
            *_corners("Pit", 2, 114.31),
        ]
    )
    r = _import(client, text)
    assert r.status_code == 201, r.text
    m = r.json()["items"][0]
    assert m["licensed_area"]["type"] == "MultiPolygon"
    assert (m["min_elevation_m"], m["max_elevation_m"]) == (180.0, 320.0)
    assert m["part_elevations"] == [None, {"min_elevation_m": 150.0, "max_elevation_m": 300.0}]
    assert m["vertical_datum"] == "1985国家高程基准" and m["vertical_datum_note"]


def test_csv_min_max_columns_and_errors(client: TestClient) -> None:
    rows = _corners("Pit", 0, 114.30, ",180,320")
    r = _import(
        client, "\n".join(["mine,part,ring,point,x,y,min_elevation_m,max_elevation_m", *rows])
    )
    assert r.status_code == 201, r.text
    assert r.json()["items"][0]["max_elevation_m"] == 320.0
    # one block, two ranges
    rows = [
        *_corners("Q", 0, 114.32, ",+320m至+180m")[:2],
        *_corners("Q", 0, 114.32, ",+300m至+180m")[2:],
    ]
    r = _import(client, "\n".join(["mine,part,ring,point,x,y,开采标高", *rows]))
    assert r.status_code == 422 and "two elevation ranges" in r.json()["detail"][0]["msg"]
    rows = _corners("Q", 0, 114.32, ",deep")
    r = _import(client, "\n".join(["mine,part,ring,point,x,y,开采标高", *rows]))
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][-1] == "开采标高"
    r = _import(
        client,
        "\n".join(
            [
                "开采标高：+180m至+180m",
                "mine,ring,point,x,y",
                *[",".join(c.split(",")[:1] + c.split(",")[2:]) for c in _corners("Q", 0, 114.32)],
            ]
        ),
    )
    assert r.status_code == 422 and "line 1" in r.json()["detail"][0]["loc"]


def test_geojson_import_properties(client: TestClient) -> None:
    fc = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "geometry": POLY,
                "properties": {
                    "name": "A",
                    "min_elevation_m": 180,
                    "max_elevation_m": 320,
                    "vertical_datum": "1985 National Height Datum",
                },
            },
            {
                "type": "Feature",
                "geometry": {"type": "Polygon", "coordinates": [SQ2]},
                "properties": {"name": "B", "开采标高": "+320m至+180m"},
            },
        ],
    }
    r = _import(client, json.dumps(fc), "m.geojson")
    assert r.status_code == 201, r.text
    a, b = r.json()["items"]
    assert (a["min_elevation_m"], a["max_elevation_m"], b["min_elevation_m"]) == (180, 320, 180)
    assert a["vertical_datum_note"] == DATUM_NOTE_1985
    fc["features"][0]["properties"]["min_elevation_m"] = 400
    fc["features"][0]["properties"]["name"] = "C"
    r = _import(client, json.dumps({**fc, "features": fc["features"][:1]}), "m.geojson")
    assert r.status_code == 422 and "min_elevation_m" in r.json()["detail"][0]["loc"]


@pytest.mark.parametrize(
    ("line", "whole", "parts"),
    [
        ("开采标高,+320m至+180m", (180.0, 320.0), {}),
        ("区块1,开采标高,+320m至+180m", None, {1: (180.0, 320.0)}),
        ("第3号区块 开采标高：+300～+150米", None, {3: (150.0, 300.0)}),
        ("part 2 elevation 300-150", None, {2: (150.0, 300.0)}),
    ],
)
def test_preamble_lines(line: str, whole: object, parts: dict) -> None:
    text, pre = split_preamble(f"{line}\nmine,ring,point,x,y\nA,0,0,1,2\n")
    assert text.startswith("mine,ring") and pre.whole == whole and pre.parts == parts


def test_other_lines_above_the_header_are_left_alone() -> None:
    raw = "licence table of 2024\nmine,ring,point,x,y\nA,0,0,1,2\n"
    assert split_preamble(raw) == (raw, split_preamble("mine\n")[1])


def _reimport(client: TestClient, text: str, name: str = "c.csv"):  # type: ignore[no-untyped-def]
    return client.post(
        "/api/v1/mines/import",
        headers=ADMIN,
        files={"file": (name, io.BytesIO(text.encode()), "text/csv")},
        data={"on_conflict": "update"},
    )


def _limits(m: dict) -> tuple:
    return (m["min_elevation_m"], m["max_elevation_m"], m["vertical_datum"], m["part_elevations"])


def test_reimport_without_elevations_keeps_the_limits(client: TestClient) -> None:
    r = _post(
        client, _mine(min_elevation_m=180, max_elevation_m=320, vertical_datum="1985国家高程基准")
    )
    assert r.status_code == 201, r.text
    kept = (180.0, 320.0, "1985国家高程基准", None)
    # a plain corner CSV (no elevation column, no preamble) updates the area only
    plain = "\n".join(
        [
            "mine,licence_no,ring,point,x,y",
            *[
                ",".join([c.split(",")[0], "C-1", *c.split(",")[2:]])
                for c in _corners("Pit", 0, 114.301)
            ],
        ]
    )
    r = _reimport(client, plain)
    assert r.status_code == 201, r.text
    assert r.json()["items"][0]["licensed_area"]["coordinates"][0][0] == [114.301, 25.80]
    assert _limits(client.get("/api/v1/mines", headers=ADMIN).json()["items"][0]) == kept
    # a GeoJSON feature without the properties likewise
    fc = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "geometry": POLY,
                "properties": {"name": "Pit", "licence_no": "C-1"},
            }
        ],
    }
    r = _reimport(client, json.dumps(fc), "m.geojson")
    assert r.status_code == 201, r.text
    assert _limits(r.json()["items"][0]) == kept
    # a range column present with empty cells clears them (the file says: no range)
    rows = [
        ",".join([c.split(",")[0], "C-1", *c.split(",")[2:]])
        for c in _corners("Pit", 0, 114.30, ",")
    ]
    r = _reimport(client, "\n".join(["mine,licence_no,ring,point,x,y,开采标高", *rows]))
    assert r.status_code == 201, r.text
    assert _limits(r.json()["items"][0]) == (None, None, "1985国家高程基准", None)
    # and a GeoJSON property set to null
    fc["features"][0]["properties"]["vertical_datum"] = None
    r = _reimport(client, json.dumps(fc), "m.geojson")
    assert _limits(r.json()["items"][0]) == (None, None, None, None)


def test_preamble_block_numbers_as_the_file_numbers_them(client: TestClient) -> None:
    # a 0-based part column: "1号区块" is the block the file numbers 1 (the second)
    text = "\n".join(
        [
            "1号区块 开采标高：+300～+150米",
            "mine,part,ring,point,x,y",
            *_corners("Pit", 0, 114.30),
            *_corners("Pit", 1, 114.31),
        ]
    )
    r = _import(client, text)
    assert r.status_code == 201, r.text
    m = r.json()["items"][0]
    assert m["part_elevations"] == [None, {"min_elevation_m": 150.0, "max_elevation_m": 300.0}]
    # a block number the mine lacks: 422 naming the line, not dropped
    text = "\n".join(
        [
            "高程基准：1985国家高程基准",
            "2号区块 开采标高：+300～+150米",
            "mine,part,ring,point,x,y",
            *_corners("Q", 0, 114.32),
            *_corners("Q", 1, 114.33),
        ]
    )
    r = _import(client, text)
    assert _loc(r) == ["body", "file", "line 2"]
    assert "block 2" in r.json()["detail"][0]["msg"] and "0, 1" in r.json()["detail"][0]["msg"]
    # no part column: every corner is block 0, so "1号区块" names no block either
    text = "\n".join(["1号区块 开采标高：+300～+150米", "mine,ring,point,x,y"])
    rows = [",".join(c.split(",")[:1] + c.split(",")[2:]) for c in _corners("Q", 0, 114.32)]
    assert _loc(_import(client, "\n".join([text, *rows]))) == ["body", "file", "line 1"]
    # ranges above the header of a file of two mines: whose are they?
    text = "\n".join(
        [
            "开采标高：+320m至+180m",
            "mine,part,ring,point,x,y",
            *_corners("R", 0, 114.34),
            *_corners("S", 0, 114.36),
        ]
    )
    r = _import(client, text)
    assert _loc(r) == ["body", "file", "line 1"] and "2 mines" in r.json()["detail"][0]["msg"]
    assert [m["name"] for m in client.get("/api/v1/mines", headers=ADMIN).json()["items"]] == [
        "Pit"
    ]


@pytest.mark.parametrize("column", ["标高", "elevation", "Elevation"])
def test_a_corner_height_column_is_not_a_range(client: TestClient, column: str) -> None:
    rows = [f"{c},{325.4 + i}" for i, c in enumerate(_corners("Pit", 0, 114.30))]
    r = _import(client, "\n".join([f"mine,part,ring,point,x,y,{column}", *rows]))
    assert r.status_code == 201, r.text
    assert _limits(r.json()["items"][0]) == (None, None, None, None)
    # a range text there is still read
    rows = _corners("Q", 0, 114.32, ",+320m至+180m")
    r = _import(client, "\n".join([f"mine,part,ring,point,x,y,{column}", *rows]))
    assert r.status_code == 201, r.text
    assert r.json()["items"][0]["min_elevation_m"] == 180.0
    # a GeoJSON feature's corner height property likewise
    fc = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "geometry": {"type": "Polygon", "coordinates": [[[x + 0.04, y] for x, y in SQ]]},
                "properties": {"name": "G", column.lower(): 325.4},
            }
        ],
    }
    r = _import(client, json.dumps(fc), "m.geojson")
    assert r.status_code == 201, r.text
    assert r.json()["items"][0]["min_elevation_m"] is None
    # the unambiguous names are ranges (a single number there is refused)
    rows = _corners("T", 0, 114.36, ",325.4")
    r = _import(client, "\n".join(["mine,part,ring,point,x,y,开采深度", *rows]))
    assert _loc(r)[-1] == "开采深度"


def test_rows_of_one_mine_disagree_on_the_datum(client: TestClient) -> None:
    rows = _corners("Pit", 0, 114.30)
    rows = [f"{c},{'1985国家高程基准' if i < 2 else 'EGM2008'}" for i, c in enumerate(rows)]
    r = _import(client, "\n".join(["mine,part,ring,point,x,y,vertical_datum", *rows]))
    assert _loc(r) == ["body", "file", "row 4", "vertical_datum"]
    assert "two vertical datums" in r.json()["detail"][0]["msg"]
    # empty cells say nothing; agreeing rows are fine
    rows = [
        f"{c},{'' if i == 1 else '1985国家高程基准'}" for i, c in enumerate(_corners("P", 0, 114.3))
    ]
    r = _import(client, "\n".join(["mine,part,ring,point,x,y,高程基准", *rows]))
    assert r.status_code == 201 and r.json()["items"][0]["vertical_datum"] == "1985国家高程基准"


FIJI = [[179.6, -16.95], [-179.6, -16.95], [-179.6, -16.55], [179.6, -16.55], [179.6, -16.95]]
SUVA = [[178.40, -18.15], [178.46, -18.15], [178.46, -18.10], [178.40, -18.10], [178.40, -18.15]]


def test_a_part_crossing_180_degrees_keeps_its_range(client: TestClient) -> None:
    own = {"min_elevation_m": 150.0, "max_elevation_m": 260.0}
    r = _post(client, _mine({"type": "Polygon", "coordinates": [FIJI]}, part_elevations=[own]))
    assert r.status_code == 201, r.text
    m = r.json()
    # stored cut at 180°: two pieces, east of the line first, each with the part's range
    pieces = m["licensed_area"]["coordinates"]
    assert [max(x for x, _ in p[0]) for p in pieces] == [180.0, -179.6]
    assert m["part_elevations"] == [own, own]
    # a MultiPolygon (Suva, then the crossing part): entries per part as given
    area = {"type": "MultiPolygon", "coordinates": [[SUVA], [FIJI]]}
    r = client.put(
        f"/api/v1/mines/{m['id']}",
        headers=ADMIN,
        json={"licensed_area": area, "part_elevations": [None, own]},
    )
    assert r.status_code == 200, r.text
    assert r.json()["part_elevations"] == [None, own, own]
    # per stored part is read as given
    three = [None, own, {"min_elevation_m": 100.0, "max_elevation_m": 200.0}]
    r = client.put(f"/api/v1/mines/{m['id']}", headers=ADMIN, json={"part_elevations": three})
    assert r.status_code == 200 and r.json()["part_elevations"] == three
    # another count says why the stored area has more parts
    r = client.put(f"/api/v1/mines/{m['id']}", headers=ADMIN, json={"part_elevations": [None]})
    assert _loc(r) == ["body", "part_elevations"]
    assert "1 more because a part crossing 180° is stored cut" in r.json()["detail"][0]["msg"]
    # the column and the line above the header disagree
    rows = [f"{c},EGM2008" for c in _corners("D", 0, 114.34)]
    text = "\n".join(
        ["高程基准：1985国家高程基准", "mine,part,ring,point,x,y,vertical_datum", *rows]
    )
    r = _import(client, text)
    assert _loc(r) == ["body", "file", "vertical_datum"]
