"""The camera model is declared once: the API's schemas and the stored JSON are derived from
the geo dataclasses, and a stored version that no longer parses is a clear 409."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Annotated, Any, get_args, get_type_hints

import annotated_types as at
import numpy as np
import pytest
from fastapi.testclient import TestClient
from pydantic import ValidationError
from sqlalchemy import create_engine, update
from sqlalchemy.orm import Session

from app.db.models import CameraCalibration
from app.errors import ConflictError, InvalidError
from app.geo.calibration import Calibration, FovEntry, FovTable, Position
from app.geo.camera import LinearZoom, Mount, ZoomStop, ZoomTable, rotation
from app.geo.local import REFRACTION_K
from app.services import camera_json
from tests.conftest import ADMIN, upload_dem
from tests.ingest_helpers import t0

DATACLASSES = (Mount, ZoomStop, LinearZoom, ZoomTable, FovEntry, FovTable, Position, Calibration)
BOUND_KEYS = {
    at.Ge: "minimum",
    at.Gt: "exclusiveMinimum",
    at.Le: "maximum",
    at.Lt: "exclusiveMaximum",
}


def _bounds(tp: Any) -> dict[str, float]:
    """The JSON-schema bounds the annotated_types metadata of an annotation states (of the
    number in `X | None`)."""
    out: dict[str, float] = {}
    inner = get_args(tp)[0] if hasattr(tp, "__metadata__") else tp
    if type(None) in get_args(inner):
        out = _bounds(next(a for a in get_args(inner) if a is not type(None)))
    for m in getattr(tp, "__metadata__", ()):
        for cls, key in BOUND_KEYS.items():
            if isinstance(m, cls):
                out[key] = next(iter(dataclasses.asdict(m).values()))  # type: ignore[call-overload]
        if isinstance(m, at.MaxLen):
            out["maxItems"] = m.max_length
        if isinstance(m, at.MinLen):
            out["minItems"] = m.min_length
    return out


def _prop(schema: dict[str, Any], name: str) -> dict[str, Any]:
    """A property's schema, with the number's own bounds where an anyOf wraps null."""
    p = schema["properties"][name]
    return next((s for s in p.get("anyOf", []) if s.get("type") == "number"), p)


@pytest.mark.parametrize("dc", DATACLASSES, ids=lambda d: d.__name__)
def test_each_model_lists_exactly_the_dataclass_fields_and_bounds(dc: type) -> None:
    """Names, bounds, defaults and required fields of the derived model are the dataclass's."""
    schema = camera_json.model_of(dc).model_json_schema()
    fields = dataclasses.fields(dc)
    assert list(schema["properties"]) == [f.name for f in fields]
    assert schema["additionalProperties"] is False
    hints = get_type_hints(dc, include_extras=True)
    required = [
        f.name
        for f in fields
        if not f.init
        or (f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING)
    ]
    assert schema.get("required", []) == required
    for f in fields:
        p = _prop(schema, f.name)
        got = {k: p[k] for k in BOUND_KEYS.values() if k in p} | {
            k: p[k] for k in ("minItems", "maxItems") if k in p
        }
        assert got == _bounds(hints[f.name]), f.name
        if f.init and f.default is not dataclasses.MISSING:
            assert schema["properties"][f.name]["default"] == camera_json.dump(f.default)


def test_the_api_speaks_the_dataclasses(client: TestClient) -> None:
    """/openapi.json: the request and answer of a version carry the Calibration fields, the
    mount and intrinsics models are the derived ones, and every calibration route has a typed
    answer."""
    api = client.get("/openapi.json").json()
    comp = api["components"]["schemas"]
    names = [f.name for f in dataclasses.fields(Calibration)]
    assert list(comp["CalibrationIn"]["properties"]) == [n for n in names if n != "position"]
    assert set(names) <= set(comp["CalibrationOut"]["properties"])
    for dc in (Mount, LinearZoom, ZoomTable, ZoomStop, FovTable, FovEntry, Position):
        assert list(comp[dc.__name__]["properties"]) == [f.name for f in dataclasses.fields(dc)]
    assert comp["Mount"]["properties"]["mount_tilt_deg"]["maximum"] == 45
    assert comp["CalibrationIn"]["properties"]["refraction_k"]["default"] == REFRACTION_K
    for path, ops in api["paths"].items():
        if "/calibrations" not in path or path.endswith("report.png"):
            continue
        for method, op in ops.items():
            ok = next(v for k, v in op["responses"].items() if k.startswith("2"))
            assert "$ref" in str(ok["content"]["application/json"]["schema"]), (method, path)


def test_a_new_dataclass_field_reaches_the_derived_model() -> None:
    """A parameter added to a dataclass is validated, bounded, defaulted and built with no
    other change (here a subclass of Mount stands in for an edited Mount)."""

    @dataclass(frozen=True)
    class Mount2(Mount):
        """A mount with one more parameter."""

        pan_scale: Annotated[float, at.Gt(0), at.Le(4), at.doc("raw units per degree")] = 1.0

    model = camera_json.model_of(Mount2)
    prop = model.model_json_schema()["properties"]["pan_scale"]
    assert prop["exclusiveMinimum"] == 0 and prop["maximum"] == 4 and prop["default"] == 1.0
    assert prop["description"] == "raw units per degree"
    got = model.model_validate({"pan_scale": 2.5, "roll_deg": 1}).geo
    assert isinstance(got, Mount2) and got.pan_scale == 2.5 and got.roll_deg == 1
    with pytest.raises(ValidationError) as err:
        model.model_validate({"pan_scale": 5})
    assert err.value.errors()[0]["loc"] == ("pan_scale",)


def test_dump_and_parse_are_inverse_and_normalise() -> None:
    """The stored form is the dataclass's; short distortion is padded, unknown keys refused."""
    cal = camera_json.new_version(
        {
            "intrinsics": {
                "model": "zoom_table",
                "stops": [
                    {"zoom": 1, "fx": 1000, "fy": 1000, "cx": 960, "cy": 540, "dist": [-0.1]},
                    {"zoom": 4, "fx": 4000, "fy": 4000, "cx": 964, "cy": 540},
                ],
            },
            "mount": {"pan_sign": -1.0, "roll_deg": 2},
        },
        1920,
        1080,
    )
    assert isinstance(cal.intrinsics, ZoomTable)
    assert cal.intrinsics.stops[0].dist == (-0.1, 0.0, 0.0, 0.0, 0.0)
    assert cal.mount == Mount(pan_sign=-1, roll_deg=2.0) and cal.refraction_k == REFRACTION_K
    cols = camera_json.columns(cal)
    assert cols["intrinsics"]["stops"][1]["dist"] == [0.0] * 5 and cols["position"] is None
    assert camera_json.parse(Calibration, cols) == cal
    fov = camera_json.new_version(
        {"intrinsics": {"model": "fov_table", "entries": [{"zoom": 1, "hfov_deg": 90}]}}, 1920, 1080
    )
    (stop,) = fov.intrinsics.stops  # fx = (W/2)/tan(hfov/2), centred
    assert (stop.zoom, stop.cx, stop.cy) == (1, 959.5, 539.5)
    assert stop.fx == pytest.approx(960.0) and stop.fy == pytest.approx(960.0)
    narrow = {
        "model": "fov_table",
        "entries": [{"zoom": 1, "hfov_deg": 60}, {"zoom": 2, "hfov_deg": 0.0101}],
    }
    with pytest.raises(InvalidError) as err:  # fx over 1e7 px: refused before it is stored
        camera_json.new_version({"intrinsics": narrow}, 1920, 1080)
    assert err.value.loc == ["body", "intrinsics", "fov_table", "entries", 1]
    assert "stops[1].fx" in err.value.message
    with pytest.raises(InvalidError) as err:
        camera_json.new_version({**cols, "mount": {"pan_sign": 2}}, 1920, 1080)
    assert err.value.loc == ["body", "mount", "pan_sign"]
    with pytest.raises(InvalidError) as err:
        camera_json.parse(Mount, {"azimuth_offset": 3.0}, ("body", "initial_mount"))
    assert err.value.loc == ["body", "initial_mount", "azimuth_offset"]


class _Row:
    """A stand-in for a stored row."""

    camera_id = 7
    version = 3

    def __init__(self, **kw: Any) -> None:
        good = camera_json.columns(Calibration(LinearZoom(1800, 1800, 959.5, 539.5)))
        self.__dict__.update({**good, **kw})


def test_load_reads_old_rows_and_names_what_no_longer_parses() -> None:
    """Rows written by earlier versions (float signs, short dist) still read; a renamed field
    or a bad value is a ConflictError naming the camera, the version and the field."""
    old = _Row(
        intrinsics={
            "model": "linear_zoom",
            "fx1": 1800,
            "fy1": 1800,
            "cx": 1,
            "cy": 1,
            "dist": [0.1],
        },
        mount={**camera_json.dump(Mount()), "pan_sign": 1.0},
    )
    got = camera_json.load(old)
    assert got.intrinsics.dist == (0.1, 0, 0, 0, 0) and got.mount.pan_sign == 1
    cases = [
        ({"mount": {"azimuth_offset": 3.0}}, "mount.azimuth_offset"),
        (
            {"intrinsics": {"model": "linear_zoom", "fx1": -5, "fy1": 1, "cx": 1, "cy": 1}},
            "intrinsics.fx1",
        ),
        ({"intrinsics": {"model": "pinhole", "f": 1800}}, "intrinsics"),
        ({"refraction_k": 7.0}, "refraction_k"),
        ({"position": {"latitude": 46.4}}, "position.longitude"),
    ]
    for kw, field in cases:
        with pytest.raises(ConflictError) as err:
            camera_json.load(_Row(**kw))
        msg = err.value.message
        assert msg.startswith(f"camera 7: calibration version 3 cannot be read ({field}: "), msg


CAL = {
    "intrinsics": {"model": "linear_zoom", "fx1": 1800.0, "fy1": 1800.0, "cx": 959.5, "cy": 539.5},
    "mount": {"azimuth_offset_deg": 0.0},
}
PTZ = {"pan": 270.0, "tilt": -8.0, "zoom": 1.0}


def test_a_stored_version_that_no_longer_parses_is_a_409(client: TestClient, db_url: str) -> None:
    """A row broken behind the API's back: reading, comparing, activating and locating answer
    409 naming the camera, the version and the field, the list names it under `unreadable`;
    detections are stored unlocated; a new version mends the camera."""
    dem = upload_dem(client, "aletsch_aster_25m_epsg21781.tif", nodata=0)
    r = client.post(
        "/api/v1/cameras",
        headers=ADMIN,
        json={
            "name": "c",
            "latitude": 46.4285,
            "longitude": 8.0937,
            "mast_height_m": 30,
            "image_width": 1920,
            "image_height": 1080,
            "dem_id": dem["id"],
        },
    )
    cid = r.json()["id"]
    base = f"/api/v1/cameras/{cid}"
    for _ in range(2):
        assert client.post(f"{base}/calibrations", headers=ADMIN, json=CAL).status_code == 201
    eng = create_engine(db_url)
    with Session(eng) as s:
        s.execute(
            update(CameraCalibration)
            .where(CameraCalibration.camera_id == cid, CameraCalibration.version == 2)
            .values(mount={"azimuth_offset": 37.5, "pan_sign": 1})
        )
        s.commit()
    eng.dispose()
    want = f"camera {cid}: calibration version 2 cannot be read (mount.azimuth_offset: "
    listed = client.get(f"{base}/calibrations", headers=ADMIN)
    assert listed.status_code == 200, listed.text  # the good versions stay listed
    assert [c["version"] for c in listed.json()["items"]] == [1]
    bad = listed.json()["unreadable"]
    assert [b["version"] for b in bad] == [2] and bad[0]["is_active"] is True
    assert bad[0]["detail"].startswith(f"camera {cid}: calibration version 2 cannot be read")
    calls = [
        client.get(f"{base}/calibrations/2", headers=ADMIN),
        client.get(f"{base}/calibrations/compare?a=1&b=2", headers=ADMIN),
        client.post(f"{base}/locate", headers=ADMIN, json={"ptz": PTZ, "points": [[960, 700]]}),
        client.get(f"{base}/footprint", headers=ADMIN, params=PTZ),
    ]
    for r in calls:
        assert r.status_code == 409, (r.request.url, r.text)
        assert r.json()["detail"].startswith(want), r.text
    det = client.post(
        "/api/v1/detections",
        headers=ADMIN,
        json={
            "camera_id": cid,
            "captured_at": t0().isoformat(),
            "ptz": PTZ,
            "objects": [{"class": "excavator", "bbox": [940, 510, 980, 540]}],
        },
    )
    assert det.status_code == 201, det.text
    d = det.json()["detections"][0]
    assert d["status"] == "unlocated" and "calibration" in d["reason"]
    assert client.get(f"{base}/calibrations/1", headers=ADMIN).status_code == 200
    assert client.post(f"{base}/calibrations/1/activate", headers=ADMIN).status_code == 200
    r = client.post(f"{base}/calibrations/2/activate", headers=ADMIN)
    assert r.status_code == 409 and r.json()["detail"].startswith(want)
    assert client.post(f"{base}/calibrations", headers=ADMIN, json=CAL).status_code == 201
    ok = client.post(f"{base}/locate", headers=ADMIN, json={"ptz": PTZ, "points": [[960, 700]]})
    assert ok.status_code == 200 and ok.json()["results"][0]["status"] == "located"


def test_fits_stored_by_earlier_versions_still_read_as_the_same_rotation() -> None:
    """Earlier versions stored reference fits unwrapped and Zhang fits unchecked: a tilt
    offset near -360 (a camera reporting tilt 0..360), roll past ±180, a negative lean, k3
    beyond ±1000. They read, and give the rotation the unwrapped values give (computed by
    the rotation of the dataclass built directly, which checks no bounds)."""
    raw = {
        "azimuth_offset_deg": 12.0,
        "pan_sign": 1.0,
        "tilt_offset_deg": -360.2,
        "tilt_sign": 1,
        "roll_deg": 180.3,
        "mount_tilt_deg": -2.0,
        "mount_tilt_azimuth_deg": 30.0,
    }
    intr = {
        "model": "zoom_table",
        "stops": [
            {
                "zoom": 1,
                "fx": 9000,
                "fy": 9000,
                "cx": 960,
                "cy": 540,
                "dist": [-0.3, 4.1, 0, 0, -1250.0],
            },
        ],
    }
    got = camera_json.load(_Row(mount=raw, intrinsics=intr))
    direct = Mount(**{**raw, "pan_sign": 1})
    for pan, tilt in ((0.0, 350.0), (123.0, 359.0), (300.0, 340.5)):
        np.testing.assert_allclose(
            rotation(got.mount, pan, tilt), rotation(direct, pan, tilt), atol=1e-12
        )
    assert got.mount.tilt_offset_deg == -360.2  # never wrapped: the elevation stays in ±90
    assert got.mount.mount_tilt_deg == 2.0 and got.intrinsics.stops[0].dist[4] == -1250.0
