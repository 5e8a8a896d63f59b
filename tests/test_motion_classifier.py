"""The motion backend's blob classifier on the demo's rendered tower-camera frames: the
scenario's excavators and trucks get their class, grey blobs (a cloud shadow, a bird) are
unknown, a template cut from a crop classifies a matching blob, and --server-assist drops
blobs of no machine's metric size once a real server's answers taught it the scale."""

from __future__ import annotations

import json
import math
import time
from collections import Counter
from datetime import UTC, datetime, timedelta
from pathlib import Path

import cv2
import httpx
import numpy as np
import pytest

from app.demo.render import World, world_for
from app.demo.scenario import CAMERAS, Preset, machines
from app.demo.simulator import SimCamera, render
from app.detect import templates
from app.detect.assist import MIN_ANSWERS
from app.detect.classify import BlobClassifier
from app.detect.motion import MotionDetector
from tests.conftest import ADMIN
from tests.servers import running_server, server_env

JPEG_Q = 82  # as the simulator posts them: JPEG chroma blur is part of the test


@pytest.fixture(scope="module")
def world() -> World:
    return world_for()


def _jpeg(img: np.ndarray) -> np.ndarray:
    return cv2.imdecode(cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, JPEG_Q])[1], 1)


def _iou(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - ix * iy
    return ix * iy / union if union > 0 else 0.0


def demo_confusion(world: World, frames: int = 60, step_s: float = 2.0) -> Counter:
    """(true class, range km band, predicted class) over every camera preset of the demo
    (a blob matching no machine is "none")."""
    fleet = machines()
    out: Counter = Counter()
    for spec in CAMERAS:
        for p in spec.presets:
            cam = SimCamera(spec, 1, presets=[Preset(p.pan, p.tilt, p.zoom, 1e9)])
            det = MotionDetector(classifier=BlobClassifier())
            for k in range(frames):
                t = 100.0 + k * step_s
                img, _, drawn, _ = render(world, cam, fleet, t)
                for b in det.detect(_jpeg(img), t):
                    hit = max(drawn, key=lambda d: _iou(d.bbox, b.bbox), default=None)
                    if hit is None or _iou(hit.bbox, b.bbox) < 0.2:
                        out[("none", 0, b.cls)] += 1
                        continue
                    e, n = hit.machine.at(t)
                    km = math.floor(math.hypot(e - spec.e, n - spec.n) / 500.0) * 0.5
                    out[(hit.machine.cls, km, b.cls)] += 1
    return out


def test_demo_excavators_and_trucks_get_their_class(world: World) -> None:
    conf = demo_confusion(world)
    by = Counter()
    for (truth, km, pred), n in conf.items():
        by[(truth, pred)] += n
        assert truth == "none" or 0.5 <= km < 2.5  # the demo's ranges: 0.5-2.5 km
    for cls in ("excavator", "truck"):
        seen = sum(n for (t, _), n in by.items() if t == cls)
        assert seen >= 80, by
        assert by[(cls, cls)] >= 0.9 * seen, by
    # never the other machine: a truck called an excavator or the reverse
    assert by[("truck", "excavator")] + by[("excavator", "truck")] <= 2, by
    # blobs of no machine (trails, ghosts) are not called machines
    assert by[("none", "excavator")] + by[("none", "truck")] <= 0.1 * sum(
        n for (t, _), n in by.items() if t == "none"
    ), by


def _sequence(world: World, paint) -> tuple[list[np.ndarray], list[tuple[int, int, int, int]]]:  # type: ignore[no-untyped-def]
    """Tower A's bare view (no machines) with `paint(img, k)` drawing something moving."""
    spec = CAMERAS[0]
    p = spec.presets[0]
    cam = SimCamera(spec, 1, presets=[Preset(p.pan, p.tilt, p.zoom, 1e9)])
    frames, boxes = [], []
    for k in range(40):
        img, *_ = render(world, cam, [], 0.0)
        boxes.append(paint(img, k))
        frames.append(_jpeg(img))
    return frames, boxes


def _classes(frames: list[np.ndarray], clf: BlobClassifier, warm: int = 15) -> list[str]:
    det = MotionDetector(classifier=clf)
    out = []
    for k, img in enumerate(frames):
        found = det.detect(img, float(k))
        if k >= warm + 3:
            out += [b.cls or "" for b in found]
    return out


def test_grey_blobs_are_unknown(world: World) -> None:
    """A cloud shadow sweeping the pit and a dark bird crossing the sky are unknown; a
    yellow machine painted the same way is an excavator (the test can fail)."""

    def shadow(img: np.ndarray, k: int) -> tuple[int, int, int, int]:
        x = 600 + 4 * k
        img[300:360, x : x + 120] = (img[300:360, x : x + 120] * 0.6).astype(np.uint8)
        return (x, 300, x + 119, 359)

    def bird(img: np.ndarray, k: int) -> tuple[int, int, int, int]:
        x = 200 + 25 * k
        cv2.ellipse(img, (x, 40), (6, 3), 0, 0, 360, (55, 55, 60), -1)
        return (x - 6, 37, x + 6, 43)

    def machine(img: np.ndarray, k: int) -> tuple[int, int, int, int]:
        x = 500 + 2 * k
        cv2.rectangle(img, (x, 420), (x + 16, 430), (40, 200, 255), -1)
        return (x, 420, x + 16, 430)

    clf = BlobClassifier()
    for paint in (shadow, bird):
        got = _classes(_sequence(world, paint)[0], clf)
        assert len(got) >= 15 and set(got) == {"unknown"}, (paint.__name__, got)
    got = _classes(_sequence(world, machine)[0], clf)
    assert len(got) >= 15 and got.count("excavator") >= 0.9 * len(got), got


def _grey_excavator(img: np.ndarray, x: int, y: int) -> None:
    """A dark grey excavator side-on (tracks, house, boom and dipper), 60 px long."""
    c = (70, 72, 75)
    cv2.rectangle(img, (x, y + 22), (x + 40, y + 30), (40, 40, 40), -1)  # tracks
    cv2.rectangle(img, (x + 4, y + 10), (x + 36, y + 22), c, -1)  # house
    cv2.rectangle(img, (x + 6, y + 2), (x + 16, y + 10), c, -1)  # cab
    pts = np.array([[x + 34, y + 12], [x + 52, y - 8], [x + 56, y - 4], [x + 38, y + 16]])
    cv2.fillPoly(img, [pts], c)  # boom
    cv2.line(img, (x + 54, y - 6), (x + 60, y + 24), c, 4)  # dipper


def test_a_template_cut_from_a_crop_classifies_a_matching_blob(
    world: World, tmp_path: Path
) -> None:
    """A grey excavator is unknown by colour; with a template cut from one frame's crop
    (saved as excavator_*.png, loaded with --templates) it is an excavator elsewhere."""

    def paint(img: np.ndarray, k: int) -> tuple[int, int, int, int]:
        x = 420 + 3 * k
        if k >= 16:  # it drives in after the background is learnt
            _grey_excavator(img, x, 400)
        return (x, 392, x + 62, 430)

    frames, boxes = _sequence(world, paint)
    assert set(_classes(frames, BlobClassifier())) == {"unknown"}
    # the template: the last frame's crop (the machine elsewhere than where it is matched,
    # on other ground); a truck silhouette is in the library too, and must not win
    t = templates.from_crop("excavator", frames[-1], boxes[-1])
    assert t is not None
    cv2.imwrite(str(tmp_path / "excavator_crop1.png"), t.grey.astype(np.uint8))
    truck = np.full((40, 70), 150, np.uint8)
    cv2.rectangle(truck, (5, 8), (64, 30), 60, -1)
    cv2.rectangle(truck, (50, 2), (64, 10), 60, -1)
    cv2.imwrite(str(tmp_path / "truck_box.png"), truck)
    (tmp_path / "notes.png").write_bytes(b"not a picture")  # no <class>_ name: skipped
    lib = templates.load_dir(tmp_path)
    assert sorted(x.cls for x in lib) == ["excavator", "truck"]
    got = _classes(frames, BlobClassifier(lib))
    assert len(got) >= 15 and got.count("excavator") >= 0.9 * len(got), got


def test_classifier_is_fast(world: World) -> None:
    """Under 2 ms a blob (the benchmark runs it on every blob of a 30-minute run); the
    median of many, taken with the process' CPU clock, not the wall."""
    frames, boxes = _sequence(
        world,
        lambda img, k: (
            cv2.rectangle(img, (500 + 2 * k, 420), (516 + 2 * k, 430), (40, 200, 255), -1),
            (500 + 2 * k, 420, 516 + 2 * k, 430),
        )[1],
    )
    clf = BlobClassifier()
    mask = np.zeros(frames[0].shape[:2], np.uint8)
    times = []
    for img, b in zip(frames, boxes, strict=True):
        mask[:] = 0
        mask[b[1] : b[3] + 1, b[0] : b[2] + 1] = 255
        for _ in range(5):
            a = time.process_time()
            assert clf.classify(img, mask, b, 4.0)[0] == "excavator"
            times.append(time.process_time() - a)
    assert sorted(times)[len(times) // 2] < 0.002


def test_server_templates_are_fetched_defensively(tmp_path: Path) -> None:
    """GET /api/v1/templates then each png_url; a bad picture and a missing one are
    skipped, a server without the API gives none (a real HTTP server of PNG files)."""
    import http.server
    import threading

    png = cv2.imencode(".png", np.tile(np.arange(0, 200, 10, dtype=np.uint8), (12, 1)))[1]
    files = {
        "/api/v1/templates": json.dumps(
            {
                "items": [
                    {
                        "id": 1,
                        "class": "excavator",
                        "width": 20,
                        "height": 12,
                        "png_url": "/api/v1/templates/1.png",
                    },
                    {"id": 2, "class": "truck", "png_url": "/api/v1/templates/2.png"},
                    {"id": 3, "class": "truck", "png_url": "/api/v1/templates/9.png"},
                    {"id": 4, "width": 5},
                ]
            }
        ).encode(),
        "/api/v1/templates/1.png": png.tobytes(),
        "/api/v1/templates/2.png": b"garbage",
    }

    class H(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            body = files.get(self.path.split("?")[0])
            self.send_response(200 if body is not None else 404)
            self.end_headers()
            self.wfile.write(body or b"{}")

        def log_message(self, *a: object) -> None:
            pass

    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), H)
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    logged: list[str] = []
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{srv.server_port}") as c:
            got = templates.fetch(c, logged.append)
            del files["/api/v1/templates"]
            none = templates.fetch(c, logged.append)
    finally:
        srv.shutdown()
    assert [(t.cls, t.grey.shape) for t in got] == [("excavator", (12, 20))]
    assert none == [] and any("404" in m for m in logged)


def _ingest_key(c: httpx.Client) -> str:
    r = c.post("/api/v1/api-keys", headers=ADMIN, json={"name": "det", "scopes": ["ingest"]})
    assert r.status_code == 201, r.text
    return r.json()["key"]


SHADOW_ROWS = (290, 330)  # its bottom in a row band (320-359) the machines reach later
SHADOW_FROM = 16  # the cloud shadow comes after the background is learnt
FRAMES = 70


def _assist_frames(world: World, folder: Path, t0: datetime) -> None:
    """Tower A at its preset, the scenario's machines, and from frame SHADOW_FROM a cloud
    shadow 140 px wide (about 70 m at 1.3 km) drifting along EX-1's rows."""
    spec = CAMERAS[0]
    p = spec.presets[0]
    cam = SimCamera(spec, 1, presets=[Preset(p.pan, p.tilt, p.zoom, 1e9)])
    fleet = machines()
    folder.mkdir()
    for k in range(FRAMES):
        img, v, _, _ = render(world, cam, fleet, 100.0 + k)
        if k >= SHADOW_FROM:
            x = 850 + 3 * (k - SHADOW_FROM)
            a, b = SHADOW_ROWS
            img[a:b, x : x + 140] = (img[a:b, x : x + 140] * 0.55).astype(np.uint8)
        name = folder / f"f{k:03d}.jpg"
        cv2.imwrite(str(name), img, [cv2.IMWRITE_JPEG_QUALITY, JPEG_Q])
        when = (t0 + timedelta(seconds=k)).isoformat()
        ptz = {"pan": v.preset.pan, "tilt": v.preset.tilt, "zoom": v.preset.zoom}
        name.with_suffix(".json").write_text(json.dumps({**ptz, "captured_at": when}))


def _is_shadow(bbox: list[float]) -> bool:
    return bbox[2] - bbox[0] > 100


def test_server_assist_drops_noise_once_the_scale_is_learnt(
    world: World, tmp_path: Path, db_url: str
) -> None:
    """A real server answers each batch with metres per pixel: the client learns it for
    the row band and from then on does not send the 70 m cloud shadow (counted), while
    every machine blob is still sent; before, the shadow went up as unknown."""
    from app.demo.site import ensure_site
    from app.detect.run import Options, run

    t0 = datetime(2026, 12, 1, 9, 0, tzinfo=UTC)
    _assist_frames(world, tmp_path / "f", t0)
    # what the detector finds in these frames, locally (MOG2 is deterministic)
    det = MotionDetector(classifier=BlobClassifier())
    local = Counter()
    for p in sorted((tmp_path / "f").glob("*.jpg")):
        for b in det.detect(cv2.imread(str(p)), 0.0):
            local["shadow" if _is_shadow(list(b.bbox)) else "machine"] += 1
    assert local["shadow"] >= 45 and local["machine"] >= 90, local
    env = server_env(db_url, tmp_path)
    with running_server(env) as base, httpx.Client(base_url=base, timeout=120, headers=ADMIN) as c:
        cam_id = ensure_site(c, world).camera_ids[0]
        opts = Options(
            source=str(tmp_path / "f"),
            server=base,
            api_key=_ingest_key(c),
            camera_id=cam_id,
            server_assist=True,
            server_templates=False,
            frame_interval_s=0.0,
        )
        logs: list[str] = []
        up = run(opts, log=lambda *a, **k: logs.append(" ".join(map(str, a))))
        assert up.pending() == 0
        stored = c.get("/api/v1/detections", params={"camera_id": cam_id, "limit": 500}).json()
    items = stored["items"]
    shadows = [d for d in items if _is_shadow(d["bbox"])]
    machines_sent = [d for d in items if not _is_shadow(d["bbox"])]
    # the shadow went up until its band's scale was known (from the answers to any blob
    # there: the shadow's own first ones), then no more
    assert 1 <= len(shadows) <= MIN_ANSWERS, len(shadows)
    assert all(d["class"] == "unknown" for d in shadows)
    assert up.stats.dropped == local["shadow"] - len(shadows) >= 40
    assert len(machines_sent) == local["machine"]  # no machine dropped
    sent_at = sorted(datetime.fromisoformat(d["captured_at"]) for d in shadows)
    assert sent_at[-1] <= t0 + timedelta(seconds=SHADOW_FROM + MIN_ANSWERS + 1)
    assert any("server-assist: dropped" in m for m in logs)
    assert any(f"{up.stats.dropped} blobs not sent" in m for m in logs)
    with running_server(env) as base:  # the same database, served again
        _template_library(base, items, tmp_path)
    # what the server measured of the shadows it got: far over any machine
    assert all((d["physics"] or {}).get("width_m", 0) > 40 for d in shadows), shadows


def _template_library(base: str, items: list[dict], tmp_path: Path) -> None:  # type: ignore[type-arg]
    """The real template API: a supervisor adds a machine's evidence crop; a detector key
    with the read scope fetches it (an ingest-only key is refused and gets none)."""
    big = max(items, key=lambda d: (d["bbox"][2] - d["bbox"][0]) * (d["class"] == "excavator"))
    with httpx.Client(base_url=base, timeout=60, headers=ADMIN) as c:
        r = c.post("/api/v1/templates", json={"detection_id": big["id"]})
        assert r.status_code == 201, r.text
        both = c.post(
            "/api/v1/api-keys",
            json={"name": "det-read", "scopes": ["ingest", "read"]},
        ).json()["key"]
        ingest = _ingest_key(c)
    logged: list[str] = []
    with httpx.Client(base_url=base, headers={"Authorization": f"Bearer {both}"}) as c:
        got = templates.fetch(c, logged.append)
    with httpx.Client(base_url=base, headers={"Authorization": f"Bearer {ingest}"}) as c:
        refused = templates.fetch(c, logged.append)
    assert [t.cls for t in got] == ["excavator"] and got[0].grey.shape == (
        r.json()["height"],
        r.json()["width"],
    )
    assert refused == [] and any("403" in m and "read scope" in m for m in logged), logged


def test_scale_book_judges_only_where_it_learnt() -> None:
    """Metres per pixel per PTZ state and row band: a blob under 0.5 m or over 40 m is
    dropped there; elsewhere (another band, another zoom) everything is sent."""
    from app.detect.assist import ScaleBook

    book = ScaleBook(log=lambda *a, **k: None)
    ptz = {"pan": 120.04, "tilt": -11.5, "zoom": 2.4}
    objs = [{"bbox": [100, 200, 110, 208]}, {"bbox": [300, 205, 320, 215]}] * 2
    answers = [
        {"index": 0, "physics": {"metres_per_px": 0.3}},
        {"index": 1, "physics": {"metres_per_px": 0.32}},
        {"index": 2, "physics": {"metres_per_px": 0.31}},
        {"index": 5, "physics": {"metres_per_px": 9.0}},  # no such object: ignored
        {"index": 0, "physics": None},  # not judged (unlocated): ignored
    ]
    assert book.keep(ptz, [0, 200, 0, 200])  # nothing known yet: a 1 px blob is sent
    book.learn(ptz, objs, answers)
    assert book.scale({**ptz, "pan": 120.01}, [0, 0, 0, 215]) == pytest.approx(0.31)
    assert not book.keep(ptz, [0, 200, 0, 200])  # 0.31 m
    assert not book.keep(ptz, [0, 150, 149, 210])  # 46 m wide
    assert book.keep(ptz, [0, 200, 15, 210])  # 5 m: a machine
    assert book.keep(ptz, [0, 0, 0, 100])  # another row band: not known
    assert book.keep({**ptz, "zoom": 3.0}, [0, 200, 0, 200])  # another zoom: not known
    # ONVIF's normalised values: 0.01 of pan (1.8°) is another state
    onvif = {"pan": 0.5, "tilt": -0.2, "zoom": 0.1, "space": "onvif"}
    book.learn(onvif, objs, answers[:3])
    assert not book.keep(onvif, [0, 200, 0, 200])
    assert book.keep({**onvif, "pan": 0.51}, [0, 200, 0, 200])
    assert (book.dropped, book.dropped_small, book.dropped_large) == (3, 2, 1)


PTZ = {"pan": 10.0, "tilt": -5.0, "zoom": 1.0}


def test_scale_book_needs_three_agreeing_answers() -> None:
    """One noisy answer (a bird's 12 m/px beside a machine's 0.05) does not make a scale:
    a band judges only with 3 answers whose max / min is at most 2."""
    from app.detect.assist import ScaleBook

    book = ScaleBook(log=lambda *a, **k: None)
    objs = [{"bbox": [100, 420, 159, 459]}, {"bbox": [900, 445, 906, 451]}]
    book.learn(
        PTZ,
        objs,
        [{"index": i, "physics": {"metres_per_px": m}} for i, m in ((0, 0.05), (1, 12.0))],
    )
    assert book.scale(PTZ, [100, 420, 159, 459]) is None
    assert book.keep(PTZ, [100, 420, 159, 459])  # 3 m at 0.05 m/px: sent
    book.learn(PTZ, objs, [{"index": 0, "physics": {"metres_per_px": 0.06}}])
    assert book.scale(PTZ, [100, 420, 159, 459]) is None  # 3 answers, spread 240: none
    fresh = ScaleBook(log=lambda *a, **k: None)
    for m in (0.05, 0.06, 0.08):
        fresh.learn(PTZ, objs, [{"index": 0, "physics": {"metres_per_px": m}}])
    assert fresh.scale(PTZ, [100, 420, 159, 459]) == pytest.approx(0.06)


def test_scale_book_never_drops_a_located_track() -> None:
    """A track the server located (plausibly sized) is always sent, even where the band's
    scale calls it noise; the remembered track ids and the bands are bounded."""
    from app.detect import assist
    from app.detect.tracking import Box

    book = assist.ScaleBook(log=lambda *a, **k: None)
    objs = [{"bbox": [100, 420, 101, 421], "track_id": f"m{i}"} for i in range(3)]
    answers = [{"index": i, "physics": {"metres_per_px": 0.05}} for i in range(3)]
    answers[0] |= {"status": "located", "plausibility": "plausible"}
    answers[1] |= {"status": "located", "plausibility": "too_small"}  # not a machine
    book.learn(PTZ, objs, answers)

    class Stats:
        dropped = 0

    found = [Box((100.0, 420.0, 101.0, 421.0), f"m{i}", "excavator", 0.9) for i in range(3)]
    st = Stats()
    sent = assist.outgoing(found, "excavator", False, PTZ, book, st)
    assert [o["track_id"] for o in sent] == ["m0"] and st.dropped == 2
    for i in range(5000):
        book._locate(f"t{i}")
    assert len(book.located) == assist.MAX_LOCATED and "t0" not in book.located
    for band in range(5000):
        y = band * assist.ROW_BAND_PX
        book.learn(PTZ, [{"bbox": [0, y, 1, y]}], [{"index": 0, "physics": {"metres_per_px": 1}}])
    assert len(book.bands) == assist.MAX_BANDS


def _still_machine_classes(fps: float, seed: int = 1) -> Counter:
    """A still yellow excavator whose box jitters by a pixel, seen at `fps`."""
    rng = np.random.default_rng(seed)
    bg = np.full((240, 400, 3), (120, 130, 140), np.uint8)
    det = MotionDetector(classifier=BlobClassifier())
    got: Counter = Counter()
    for i in range(int(4 * fps) + 20):
        f = bg.copy()
        if i >= 20:
            dx, dy = (int(v) for v in rng.integers(-1, 2, 2))
            cv2.rectangle(f, (200 + dx, 120 + dy), (230 + dx, 142 + dy), (0, 200, 240), -1)
        for b in det.detect(f, i / fps):
            if i >= 20 + fps:
                got[b.cls] += 1
    return got


def test_centroid_jitter_is_not_speed() -> None:
    """A still machine's speed is its displacement over a second: at 25 fps its jitter
    does not make it a driving truck (as it did per frame)."""
    for fps in (1.0, 25.0):
        got = _still_machine_classes(fps)
        assert sum(got.values()) >= 3 * fps and got["excavator"] >= 0.9 * sum(got.values()), (
            fps,
            got,
        )


def _client(handler, base: str = "http://srv") -> httpx.Client:  # type: ignore[no-untyped-def]
    return httpx.Client(transport=httpx.MockTransport(handler), base_url=base)


def _png(w: int, h: int) -> bytes:
    row = (np.arange(w) * 255 // max(w - 1, 1)).astype(np.uint8)
    return cv2.imencode(".png", np.tile(row, (h, 1)))[1].tobytes()


def test_template_pagination_ends() -> None:
    """Endless pages (empty ones, a repeated cursor, one entry each) stop: at most
    limit // 50 + 2 requests, and the default limit is the server's cap of 500."""
    calls: list[httpx.Request] = []

    def pages(kind: str):  # type: ignore[no-untyped-def]
        def h(req: httpx.Request) -> httpx.Response:
            calls.append(req)
            n = len(calls)
            nxt = None if n > 200 else ("same" if kind == "repeat" else f"c{n}")
            items = [] if kind == "empty" else [{"class": "truck", "id": n}]
            if req.url.path != "/api/v1/templates":
                return httpx.Response(404)
            return httpx.Response(200, json={"items": items, "next_cursor": nxt})

        return h

    for kind, most in (("empty", 1), ("repeat", 2), ("one", 500 // 50 + 2)):
        calls.clear()
        with _client(pages(kind)) as c:
            templates.fetch(c)
        lists = [r for r in calls if r.url.path == "/api/v1/templates"]
        assert len(lists) == most, (kind, len(lists))
        assert lists[0].url.params["limit"] == "500"


def test_template_fetch_caps_size_and_host() -> None:
    """The key goes to no other host and no path outside the templates; a PNG over 1 MB
    (by Content-Length or as read), or saying it is over 4096 px, is refused unread; one
    over 512 px is shrunk to 128."""
    big = np.random.default_rng(0).integers(0, 255, (1100, 1100), np.uint8)
    huge = cv2.imencode(".png", big)[1].tobytes()
    assert len(huge) > templates.MAX_PNG_BYTES
    bodies = {
        "/api/v1/templates/1.png": _png(40, 20),
        "/api/v1/templates/2.png": _png(600, 300),
        "/api/v1/templates/3.png": huge,
        "/api/v1/templates/5.png": _png(5000, 600),
    }
    urls = [
        "/api/v1/templates/1.png",
        "http://srv/api/v1/templates/2.png",  # same host
        "/api/v1/templates/3.png",
        "/api/v1/templates/4.png",  # streamed, no Content-Length
        "/api/v1/templates/5.png",
        "http://evil.example/api/v1/templates/1.png",
        "https://srv/api/v1/templates/1.png",  # another scheme (port)
        "//evil.example/api/v1/templates/1.png",
        "/api/v1/templates/../api-keys",
    ]
    seen: list[str] = []

    def h(req: httpx.Request) -> httpx.Response:
        seen.append(str(req.url))
        if req.url.path == "/api/v1/templates":
            return httpx.Response(200, json=[{"class": "truck", "png_url": u} for u in urls])
        if req.url.path.endswith("4.png"):
            return httpx.Response(200, content=iter([huge[:500_000]] * 3))
        body = bodies.get(req.url.path)
        return httpx.Response(200 if body else 404, content=body or b"")

    logged: list[str] = []
    with _client(h) as c:
        got = templates.fetch(c, logged.append)
    assert [t.grey.shape for t in got] == [(20, 40), (64, 128)]
    assert all(u.startswith("http://srv/api/v1/templates") for u in seen), seen
    assert len(seen) == 6 and sum("not under" in m for m in logged) == 4, (seen, logged)


def test_template_folder_names_and_bad_files(tmp_path: Path) -> None:
    """`dump_truck_1.png` is a dump_truck, `truck.png` a truck; a folder, an unreadable
    file and one over 1 MB are skipped (logged), as is a name of no class."""
    for name, (w, h) in {"dump_truck_1.png": (40, 20), "truck.png": (30, 30)}.items():
        (tmp_path / name).write_bytes(_png(w, h))
    (tmp_path / "drill_rig_big.png").write_bytes(_png(700, 100))
    (tmp_path / "excavator_dir.png").mkdir()
    (tmp_path / "excavator_mem.png").symlink_to("/proc/self/mem")  # read: EIO
    (tmp_path / "loader_huge.png").write_bytes(b"\x89PNG" + bytes(templates.MAX_PNG_BYTES))
    (tmp_path / "9_bad.png").write_bytes(_png(40, 20))
    logged: list[str] = []
    lib = templates.load_dir(tmp_path, logged.append)
    assert sorted((t.cls, t.grey.shape) for t in lib) == [
        ("drill_rig", (18, 128)),
        ("dump_truck", (20, 40)),
        ("truck", (30, 30)),
    ]
    for name in ("excavator_dir", "excavator_mem", "loader_huge", "9_bad"):
        assert any(name in m for m in logged), (name, logged)
    assert [templates.class_of(n) for n in ("a_b_c.png", "x.jpg", "_x.png")] == ["a_b", None, None]


def test_live_sources_keep_no_answers(tmp_path: Path) -> None:
    """The server's answers are kept (for --results) from a folder or file only: a live
    stream's would grow without end."""
    from app.detect.run import keeps_answers

    (tmp_path / "clip.mp4").write_bytes(b"")
    assert keeps_answers(str(tmp_path)) and keeps_answers(str(tmp_path / "clip.mp4"))
    assert not keeps_answers("rtsp://cam.example/stream1")


def test_grey_bgra_frames_and_boxes_off_the_frame_are_classified() -> None:
    """A BGRA frame is read as its BGR, a grey one (no hue: no yellow paint) is not an
    excavator (a bright blob may be a white truck body), a box
    past the frame's edge is clamped to it; a float frame is refused by name."""
    frame = np.full((100, 200, 3), 120, np.uint8)
    frame[40:50, 60:80] = (0, 160, 255)  # construction yellow (hue 38: above the split)
    c = BlobClassifier()
    bgr = c.classify(frame, None, (60, 40, 79, 49))
    assert bgr[0] == "excavator"
    bgra = np.dstack([frame, np.full(frame.shape[:2], 255, np.uint8)])
    assert c.classify(bgra, None, (60, 40, 79, 49)) == bgr
    for grey in (cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY), frame[..., :1].copy()):
        cls, conf = c.classify(grey, None, (60, 40, 79, 49))
        assert cls != "excavator" and 0.0 <= conf <= 1.0
    # wholly off the frame: nothing to judge, even beside an excavator at the frame's edge
    edge = frame.copy()
    edge[40:50, 180:200] = (0, 160, 255)
    assert c.classify(edge, None, (180, 40, 199, 49))[0] == "excavator"
    assert c.classify(edge, None, (200.5, 40, 230, 49)) == ("unknown", 1.0)
    assert c.classify(frame, None, (-50, -50, -10, -10)) == ("unknown", 1.0)
    # a box reaching past the edge is clamped to the part in the frame
    assert c.classify(edge, None, (180, 40, 230, 49))[0] == "excavator"
    with pytest.raises(ValueError, match="8-bit"):
        c.classify(frame.astype(np.float32), None, (60, 40, 79, 49))
    with pytest.raises(ValueError, match="empty"):
        c.classify(np.zeros((0, 0), np.uint8), None, (0, 0, 1, 1))
