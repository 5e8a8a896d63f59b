"""Uploads cannot make the server read its own files, fetch URLs or decode bombs (issue 14:
defects 2 and 9, and the image sizes of 13)."""

from __future__ import annotations

import contextlib
import http.server
import os
import struct
import threading
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import cv2
import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient
from rasterio.io import MemoryFile
from rasterio.transform import from_origin

from app.geo.errors import GeoError
from app.geo.images import read_header
from tests.conftest import ADMIN
from tests.ingest_helpers import jpeg, make_site
from tests.servers import running_server, server_env
from tests.test_spatial_api import PTZ, _camera

GEO = "<SRS>EPSG:32650</SRS><GeoTransform>500000,30,0,3000000,0,-30</GeoTransform>"


@contextlib.contextmanager
def loopback_http() -> Iterator[tuple[str, list[str]]]:
    """A real HTTP server on loopback; yields its URL and the requests it received."""
    hits: list[str] = []

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            hits.append(f"{self.command} {self.path}")
            self.send_response(404)
            self.end_headers()

        def do_HEAD(self) -> None:
            self.do_GET()

        def log_message(self, *args: Any) -> None:
            pass

    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    try:
        yield f"http://127.0.0.1:{srv.server_address[1]}", hits
    finally:
        srv.shutdown()
        srv.server_close()


def geotiff(size: int = 20, tags: dict[str, dict[str, str]] | None = None) -> bytes:
    """A GeoTIFF of heights; past 1000 cells a side, sparse deflate tiles (a few KB)."""
    sparse = size > 1000
    opts: dict[str, Any] = {"tiled": True, "blockxsize": 4096, "blockysize": 4096}
    opts |= {"compress": "deflate", "sparse_ok": True, "BIGTIFF": "YES"} if sparse else {}
    with MemoryFile() as mem:
        with mem.open(
            driver="GTiff",
            width=size,
            height=size,
            count=1,
            dtype="uint8" if sparse else "float32",
            crs="EPSG:32650",
            transform=from_origin(500000, 3000000, 30, 30),
            **(opts if sparse else {}),
        ) as dst:
            if sparse:
                dst.write(np.full((1, 16, 16), 7, np.uint8), window=((0, 16), (0, 16)))
            else:
                dst.write(np.random.default_rng(1).uniform(100, 200, (1, size, size)).astype("f4"))
            for ns, items in (tags or {}).items():
                dst.update_tags(ns=ns, **items)
        return bytes(mem.read())


def vrt(band: str) -> bytes:
    """A 20x20 VRT with one band described by `band`."""
    return f'<VRTDataset rasterXSize="20" rasterYSize="20">{GEO}{band}</VRTDataset>'.encode()


def source(path: str) -> str:
    """A VRT band that reads another dataset."""
    return (
        '<VRTRasterBand dataType="Float32" band="1"><SimpleSource>'
        f'<SourceFilename relativeToVRT="0">{path}</SourceFilename><SourceBand>1</SourceBand>'
        "</SimpleSource></VRTRasterBand>"
    )


PASSWD = (
    '<VRTRasterBand dataType="Byte" band="1" subClass="VRTRawRasterBand">'
    '<SourceFilename relativetoVRT="0">/etc/passwd</SourceFilename>'
    "<ImageOffset>0</ImageOffset><PixelOffset>1</PixelOffset><LineOffset>20</LineOffset>"
    "</VRTRasterBand>"
)


def bomb_jpeg(width: int, height: int) -> bytes:
    """A real 8x8 JPEG whose frame header is patched to declare width x height."""
    data = bytearray(jpeg(8, 8))
    sof = data.find(b"\xff\xc0")
    data[sof + 5 : sof + 9] = struct.pack(">HH", height, width)
    return bytes(data)


def refused(client: Any, r: httpx.Response, needle: str) -> None:
    """A 422 naming the file with `needle` in its message, and no DEM stored."""
    assert r.status_code == 422, r.text
    detail = r.json()["detail"][0]
    assert detail["loc"] == ["body", "file"] and needle in detail["msg"], detail
    assert client.get("/api/v1/dems", headers=ADMIN).json()["items"] == []


def post_dem(client: Any, payload: bytes) -> httpx.Response:
    """Upload bytes as a DEM."""
    files = {"file": ("x.tif", payload, "image/tiff")}
    return client.post("/api/v1/dems", headers=ADMIN, data={"name": "x"}, files=files)


def test_a_vrt_cannot_read_server_files(client: TestClient, tmp_path: Path) -> None:
    """A VRT that reads /etc/passwd or a GeoTIFF on the server's disk is not opened."""
    local = tmp_path / "secret.tif"
    local.write_bytes(geotiff())
    for payload in (vrt(PASSWD), vrt(source(str(local)))):
        refused(client, post_dem(client, payload), "only GeoTIFF")


def test_nothing_an_upload_names_is_opened_or_fetched(client: TestClient, tmp_path: Path) -> None:
    """VRT sources and a GeoTIFF's external-overview pointer: no request reaches loopback."""
    local = tmp_path / "other.tif"
    local.write_bytes(geotiff())
    with loopback_http() as (base, hits):
        refused(client, post_dem(client, vrt(source(f"/vsicurl/{base}/dem.tif"))), "GeoTIFF")
        for target in (f"/vsicurl/{base}/ovr.tif", str(local), ":::BASE:::x.ovr"):
            pointing = geotiff(tags={"OVERVIEWS": {"OVERVIEW_FILE": target}})
            refused(client, post_dem(client, pointing), "points at other files")
        assert hits == []
    assert post_dem(client, geotiff()).status_code == 201  # the same GeoTIFF, self-contained


def test_images_disguised_as_dems_are_refused(client: TestClient) -> None:
    """PNG and JPEG bytes sent as a DEM: only GeoTIFF is opened."""
    grey = np.full((20, 20), 120, np.uint8)
    for ext in (".png", ".jpg"):
        refused(client, post_dem(client, cv2.imencode(ext, grey)[1].tobytes()), "only GeoTIFF")


@pytest.mark.parametrize("size", [16000, 100000])
def test_geotiff_bombs_are_refused_before_reading(client: TestClient, size: int) -> None:
    """A few KB of sparse tiles declaring 16000² or 100000² cells: 422, nothing stored."""
    payload = geotiff(size)
    assert len(payload) < 100_000
    refused(client, post_dem(client, payload), "over the limit of 100,000,000")


def test_a_dem_whose_metric_grid_would_be_a_bomb_is_refused(client: TestClient) -> None:
    """A 60000x2 strip in degrees (20° of longitude at 70° N, 120 k cells) would resample to
    60020x3160 = 190 M metric cells: 422 before the grid is allocated."""
    with MemoryFile() as mem:
        with mem.open(
            driver="GTiff",
            width=60000,
            height=2,
            count=1,
            dtype="float32",
            crs="EPSG:4326",
            transform=from_origin(0, 70, 20 / 60000, 0.01),
        ) as dst:
            dst.write(np.full((1, 2, 60000), 100, np.float32))
        strip = bytes(mem.read())
    refused(client, post_dem(client, strip), "resampled to metres")


def test_jpeg_headers_are_read_like_a_decoder() -> None:
    """Dims come from the one frame header; an EXIF-style thumbnail inside an APP segment is
    skipped, a second frame header is refused."""
    real = jpeg(1920, 1080)
    assert (read_header(real).width, read_header(real).height) == (1920, 1080)
    thumb = bomb_jpeg(30000, 30000)
    app1 = b"\xff\xe1" + struct.pack(">H", len(thumb) + 2) + thumb
    with_thumb = real[:2] + app1 + real[2:]
    assert cv2.imdecode(np.frombuffer(with_thumb, np.uint8), cv2.IMREAD_GRAYSCALE).shape == (
        1080,
        1920,
    )
    assert (read_header(with_thumb).width, read_header(with_thumb).height) == (1920, 1080)
    sof = real.find(b"\xff\xc0")
    end = sof + 2 + int.from_bytes(real[sof + 2 : sof + 4], "big")
    big = real[sof : sof + 5] + struct.pack(">HH", 30000, 30000) + real[sof + 9 : end]
    with pytest.raises(GeoError, match="more than one"):
        read_header(real[:end] + big + real[end:])


def test_frame_bombs_are_refused_before_decoding(client: TestClient) -> None:
    """JPEGs declaring 30000² and 65500² pixels: 422 naming the file, nothing stored."""
    s = make_site(client)
    form = {"captured_at": datetime.now(UTC).isoformat(), **{k: str(v) for k, v in PTZ.items()}}
    for w, h in ((30000, 30000), (65500, 65500), (8000, 8000)):
        files = {"file": ("f.jpg", bomb_jpeg(w, h), "image/jpeg")}
        r = client.post(
            f"/api/v1/cameras/{s.camera_id}/frames", headers=ADMIN, data=form, files=files
        )
        assert r.status_code == 422, r.text
        detail = r.json()["detail"][0]
        assert detail["loc"] == ["body", "file"] and "over the limit of 50 MP" in detail["msg"]
    assert (
        client.get(f"/api/v1/cameras/{s.camera_id}/frames/latest", headers=ADMIN).status_code == 404
    )


def test_calibration_bombs_are_refused_before_decoding(client: TestClient) -> None:
    """Calibration images declaring 30000² and 65500²: 422 naming files, nothing stored."""
    cid = _camera(client, with_mine=False)
    files = [("files", (f"b{w}.jpg", bomb_jpeg(w, w), "image/jpeg")) for w in (30000, 65500, 9000)]
    form = {"pattern": "acircles", "size": "4x11", "spacing_mm": "20"}
    url = f"/api/v1/cameras/{cid}/calibrations"
    r = client.post(f"{url}/intrinsics", headers=ADMIN, data=form, files=files)
    assert r.status_code == 422, r.text
    detail = r.json()["detail"][0]
    assert detail["loc"] == ["body", "files"] and detail["msg"].count("over the limit") == 3
    assert client.get(url, headers=ADMIN).json()["items"] == []


def _server_pid(base: str) -> int:
    """The pid of the `pitwatch serve` child of this process listening at `base`."""
    port = base.rsplit(":", 1)[1]
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        with contextlib.suppress(OSError):
            argv = (entry / "cmdline").read_bytes().split(b"\0")
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            if ppid == os.getpid() and b"serve" in argv and port.encode() in argv:
                return int(entry.name)
    raise AssertionError(f"no server process on port {port}")


def _peak_rss_mb(pid: int) -> float:
    """The process's peak resident memory (VmHWM), MiB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmHWM")


@pytest.mark.slow
def test_bombs_cost_a_real_server_no_memory(tmp_path: Path) -> None:
    """On a `pitwatch serve` process: a JPEG frame, a GeoTIFF DEM and calibration images that
    declare gigapixels are refused, and the server's peak RSS grows by under 100 MiB."""
    env = server_env(f"sqlite:///{tmp_path / 'p.db'}", tmp_path)
    with running_server(env) as base, httpx.Client(base_url=base, timeout=300) as c:
        pid = _server_pid(base)
        cid = _camera(c, with_mine=False)  # type: ignore[arg-type]
        before = _peak_rss_mb(pid)
        form = {"captured_at": datetime.now(UTC).isoformat(), **{k: str(v) for k, v in PTZ.items()}}
        files = {"file": ("f.jpg", bomb_jpeg(30000, 30000), "image/jpeg")}
        codes = [c.post(f"/api/v1/cameras/{cid}/frames", headers=ADMIN, data=form, files=files)]
        codes.append(post_dem(c, geotiff(16000)))
        cal = [("files", ("b.jpg", bomb_jpeg(30000, 30000), "image/jpeg"))] * 3
        form = {"pattern": "acircles", "size": "4x11", "spacing_mm": "20"}
        url = f"/api/v1/cameras/{cid}/calibrations/intrinsics"
        codes.append(c.post(url, headers=ADMIN, data=form, files=cal))
        grew = _peak_rss_mb(pid) - before
        print(f"server peak RSS grew by {grew:.1f} MiB")
        assert grew < 100, f"peak RSS grew by {grew:.0f} MiB"
        assert [r.status_code for r in codes] == [422, 422, 422], [r.text[:200] for r in codes]
