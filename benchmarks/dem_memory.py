"""Country-scale DEMs (issue 19): server memory and time to first locate.

Run: python benchmarks/dem_memory.py [--size 10000] [--runs 3]

Through a real `pitwatch serve` subprocess on SQLite: uploads a `--size`² synthetic float32
DEM (10 m cells; and the NZ 1 km DEM when present), reads the server's peak RSS (VmHWM,
reset through /proc/PID/clear_refs before each phase), restarts the server and times the
first locate in a cold process (the window decoded, the site built), once with the blob
read from the database (another machine: its file cache emptied) and once from this
machine's file cache (3 s after the start: the app warms the caster up), then adds
cameras with 3 km and 20 km max_range_m and prints the RSS growth per camera. The
baseline is the previous code's whole-grid approach on the same stored blob, in a fresh
subprocess: decode the whole grid, build the caster's terrain and local frame over it
(what the first camera on a DEM cost before), and the previous import (as kept in
`_OLD_IMPORT` below: the upload's bytes read and decoded whole, as `git show
361e62f:app/geo/dem.py` did) — ratios printed. Each figure: median (min-max) of `--runs`.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import rasterio
from pyproj import Transformer
from rasterio.transform import from_origin

ROOT = Path(__file__).resolve().parents[1]
NZ = ROOT.parent / "shared" / "data" / "dem" / "nz_elev_1000m_nztm.tif"
KEY = "bench-admin-key-0123456789abcdef"
AUTH = {"Authorization": f"Bearer {KEY}"}
X0, Y0, CELL = 400_000.0, 5_200_000.0, 10.0
sys.path.insert(0, str(ROOT))
from tests.test_spatial_api import CAL  # noqa: E402  (the tests' camera model)

LOCATE = {"ptz": {"pan": 90.0, "tilt": -10.0, "zoom": 1.0}, "points": [[960, 900], [300, 800]]}


def synthetic(path: Path, n: int) -> None:
    """An n x n float32 UTM 32N GeoTIFF of hills with noise (tiled, deflate: as a survey
    office would send it), written in strips."""
    prof = {
        "driver": "GTiff",
        "width": n,
        "height": n,
        "count": 1,
        "dtype": "float32",
        "crs": "EPSG:32632",
        "transform": from_origin(X0, Y0, CELL, CELL),
        "nodata": -9999.0,
        "tiled": True,
        "blockxsize": 256,
        "blockysize": 256,
        "compress": "deflate",
        "BIGTIFF": "IF_SAFER",
    }
    rng = np.random.default_rng(1)
    with rasterio.open(path, "w", **prof) as dst:
        for r in range(0, n, 1024):
            h = min(1024, n - r)
            y, x = np.mgrid[r : r + h, 0:n].astype(np.float32)
            z = 1500 + 300 * np.sin(x / 700) * np.cos(y / 900) + 50 * np.sin(x / 90 + y / 130)
            z += rng.normal(0, 0.3, z.shape).astype(np.float32)
            dst.write(z.astype(np.float32), 1, window=((r, r + h), (0, n)))


def status(pid: int) -> dict[str, int]:
    """VmRSS and VmHWM of a process, bytes."""
    out = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(("VmRSS", "VmHWM")):
            out[line.split(":")[0]] = int(line.split()[1]) * 1024
    return out


def reset_peak(pid: int) -> None:
    """Reset a process's VmHWM to its current RSS (Linux clear_refs 5)."""
    Path(f"/proc/{pid}/clear_refs").write_text("5")


class Server:
    """`pitwatch serve` on SQLite in `data`, one process."""

    def __init__(self, data: Path, port: int) -> None:
        env = {k: v for k, v in os.environ.items() if not k.startswith("PITWATCH_")}
        env |= {
            "PITWATCH_DATA_DIR": str(data),
            "PITWATCH_BOOTSTRAP_ADMIN_KEY": KEY,
            "PITWATCH_RUN_CHECKS": "false",
        }
        self.log = (data.parent / "server.log").open("a")
        cmd = [sys.executable, "-m", "app.cli", "serve", "--port", str(port)]
        self.proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=self.log, stderr=self.log)
        self.base = f"http://127.0.0.1:{port}"
        for _ in range(300):
            try:
                if httpx.get(f"{self.base}/api/v1/health", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                time.sleep(0.1)
        else:
            raise SystemExit("server did not start")
        self.c = httpx.Client(base_url=self.base, headers=AUTH, timeout=600)

    def stop(self) -> None:
        """Stop it."""
        self.c.close()
        self.proc.terminate()
        self.proc.wait(30)
        self.log.close()


def upload(s: Server, path: Path, name: str) -> tuple[dict[str, Any], float, int]:
    """POST a DEM file; (body, seconds, peak RSS during it)."""
    reset_peak(s.proc.pid)
    t = time.perf_counter()
    with path.open("rb") as f:
        r = s.c.post("/api/v1/dems", data={"name": name}, files={"file": (path.name, f)})
    dt = time.perf_counter() - t
    assert r.status_code == 201, r.text
    return r.json(), dt, status(s.proc.pid)["VmHWM"]


def camera(s: Server, dem_id: int, lat: float, lon: float, rng: float) -> int:
    """A calibrated camera on a DEM."""
    body = {
        "name": f"c{lat:.4f}",
        "latitude": lat,
        "longitude": lon,
        "mast_height_m": 30,
        "max_range_m": rng,
        "image_width": 1920,
        "image_height": 1080,
        "dem_id": dem_id,
    }
    r = s.c.post("/api/v1/cameras", json=body)
    assert r.status_code == 201, r.text
    cid = r.json()["id"]
    assert s.c.post(f"/api/v1/cameras/{cid}/calibrations", json=CAL).status_code == 201
    return cid


def locate(s: Server, cid: int) -> tuple[float, str]:
    """Time one locate; (seconds, status of the first point)."""
    t = time.perf_counter()
    r = s.c.post(f"/api/v1/cameras/{cid}/locate", json=LOCATE)
    dt = time.perf_counter() - t
    assert r.status_code == 200, r.text
    return dt, r.json()["results"][0]["status"]


def latlon(x: float, y: float) -> tuple[float, float]:
    """WGS84 (lat, lon) of a UTM 32N point."""
    lon, lat = Transformer.from_crs("EPSG:32632", "EPSG:4326", always_xy=True).transform(x, y)
    return lat, lon


_OLD_SITE = """
import sys, time, sqlite3, numpy as np
sys.path.insert(0, sys.argv[1])
from app.geo.dem import grid_from_geotiff
from app.geo.local import LocalFrame
from app.geo.raycast import Terrain
def rss():
    return {l.split(':')[0]: int(l.split()[1]) * 1024 for l in open('/proc/self/status')
            if l.startswith(('VmRSS', 'VmHWM'))}
con = sqlite3.connect(sys.argv[2])
blob, rec = con.execute('select b.data, d.datum_transformation from dems d join dem_blobs b '
                        'on b.dem_id = d.id where d.id = ?', (int(sys.argv[3]),)).fetchone()
import json
rec = json.loads(rec) if rec else None
base = rss()['VmRSS']
t = time.perf_counter()
grid = grid_from_geotiff(blob, rec)             # the whole grid, as get_grid did
terr = Terrain.from_grid(grid)                  # the caster's pyramid over all of it
frame = LocalFrame.build(grid, float(sys.argv[4]), float(sys.argv[5]), 3000.0)
dt = time.perf_counter() - t
r = rss()
print(json.dumps({'seconds': dt, 'growth': r['VmRSS'] - base, 'peak': r['VmHWM']}))
"""

_OLD_IMPORT = """
import sys, json, numpy as np
from rasterio.io import MemoryFile
def rss():
    return {l.split(':')[0]: int(l.split()[1]) * 1024 for l in open('/proc/self/status')
            if l.startswith(('VmRSS', 'VmHWM'))}
base = rss()['VmRSS']
data = open(sys.argv[1], 'rb').read()           # the API read the upload whole
with MemoryFile(data) as mem, mem.open() as src:
    raw = src.read(1, masked=False)             # the previous _read_single_band
    nd = src.nodata
mask = ~np.isfinite(raw)
if nd is not None:
    mask |= raw == np.float64(nd)
band = raw.astype(np.float32)
del raw
band[mask] = np.nan
finite = np.isfinite(band)                      # the previous describe()
lo, hi = float(np.nanmin(band)), float(np.nanmax(band))
with MemoryFile() as mem:                       # the previous grid_to_geotiff
    with mem.open(driver='GTiff', width=band.shape[1], height=band.shape[0], count=1,
                  dtype='float32', compress='deflate', predictor=3, tiled=True) as dst:
        dst.write(band, 1)
    blob = bytes(mem.read())
print(json.dumps({'peak': rss()['VmHWM'], 'base': base}))
"""


def py(code: str, *args: str) -> dict[str, Any]:
    """Run a snippet in a fresh Python; its JSON line."""
    out = subprocess.run(
        [sys.executable, "-c", code, *args], cwd=ROOT, capture_output=True, text=True, check=True
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def one_run(size: int, work: Path, port: int) -> dict[str, float]:
    """One full measurement; figures in MB and seconds."""
    from tests.servers import free_port

    data = work / "data"
    src = work / f"synthetic_{size}.tif"
    if not src.exists():
        synthetic(src, size)
    m: dict[str, float] = {"upload_file_mb": src.stat().st_size / 1e6}
    s = Server(data, port or free_port())
    m["idle_rss_mb"] = status(s.proc.pid)["VmRSS"] / 1e6
    body, m["upload_s"], peak = upload(s, src, "synthetic")
    m["upload_peak_rss_mb"] = peak / 1e6
    m["upload_growth_mb"] = m["upload_peak_rss_mb"] - m["idle_rss_mb"]
    dem_id = body["id"]
    side = size * CELL
    lat, lon = latlon(X0 + side * 0.3, Y0 - side * 0.3)
    first = camera(s, dem_id, lat, lon, 3000.0)
    nz_cam = None
    if NZ.exists():
        nz, m["nz_upload_s"], peak = upload(s, NZ, "nz")
        m["nz_upload_peak_rss_mb"] = peak / 1e6
        nz_cam = camera(s, nz["id"], -43.595, 170.142, 20000.0)  # near Aoraki / Mt Cook
    s.stop()
    # a cold process on another machine: the blob read from the database (the file cache
    # emptied), then a cold process on a machine that has it in its file cache
    for f in (data / "dem-cache").glob(f"{dem_id}-*"):  # dem_files' directory
        f.unlink()
    s = Server(data, port or free_port())
    time.sleep(3)  # the app's start-up warm-up of the caster
    m["first_locate_from_db_s"], st = locate(s, first)
    assert st == "located", st
    s.stop()
    s = Server(data, port or free_port())
    time.sleep(3)
    pid = s.proc.pid
    reset_peak(pid)
    before = status(pid)["VmRSS"]
    m["first_locate_s"], st = locate(s, first)
    assert st == "located", st
    after = status(pid)
    m["first_locate_rss_growth_mb"] = (after["VmRSS"] - before) / 1e6
    m["first_locate_peak_rss_mb"] = after["VmHWM"] / 1e6
    m["second_locate_s"], _ = locate(s, first)
    if nz_cam is not None:
        m["nz_first_locate_s"], m["nz_status_located"] = locate(s, nz_cam)[0], 1.0
    per: dict[float, list[float]] = {3000.0: [], 20000.0: []}
    k = 0
    for rng in (3000.0, 20000.0):
        for _ in range(3):
            k += 1
            # distinct windows: cameras 6 km apart (on 100 km) along a diagonal
            la, lo = latlon(X0 + side * (0.3 + 0.05 * k), Y0 - side * (0.5 + 0.04 * k))
            cid = camera(s, dem_id, la, lo, rng)
            r0 = status(pid)["VmRSS"]
            locate(s, cid)
            per[rng].append((status(pid)["VmRSS"] - r0) / 1e6)
    m["per_camera_3km_mb"] = statistics.median(per[3000.0])
    m["per_camera_20km_mb"] = statistics.median(per[20000.0])
    m["server_peak_rss_mb"] = status(pid)["VmHWM"] / 1e6
    s.stop()
    # the previous code, on the same stored blob and upload file, in fresh processes
    old = py(_OLD_SITE, str(ROOT), str(data / "pitwatch.db"), str(dem_id), str(lat), str(lon))
    m["old_first_camera_mb"] = old["growth"] / 1e6
    m["old_first_camera_s"] = old["seconds"]
    imp = py(_OLD_IMPORT, str(src))
    m["old_import_peak_rss_mb"] = imp["peak"] / 1e6
    m["old_import_growth_mb"] = (imp["peak"] - imp["base"]) / 1e6
    return m


def main() -> None:
    """Run and print."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=10000)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--port", type=int, default=0)
    a = ap.parse_args()
    sys.path.insert(0, str(ROOT))
    runs = []
    with tempfile.TemporaryDirectory(prefix="pitwatch-dem-bench-") as tmp:
        for i in range(a.runs):
            work = Path(tmp) / f"run{i}"
            work.mkdir()
            src = Path(tmp) / f"synthetic_{a.size}.tif"
            if not src.exists():
                synthetic(src, a.size)
            os.link(src, work / src.name)
            runs.append(one_run(a.size, work, a.port))
            print(f"run {i + 1}: " + json.dumps({k: round(v, 3) for k, v in runs[-1].items()}))
    print(f"\n{a.size}x{a.size} float32 synthetic DEM, {a.runs} runs: median (min-max)")
    for key in runs[0]:
        vals = [r[key] for r in runs if key in r]
        med = statistics.median(vals)
        print(f"  {key:28s} {med:10.3f}  ({min(vals):.3f}-{max(vals):.3f})")
    for what, key in (("3 km", "per_camera_3km_mb"), ("20 km", "per_camera_20km_mb")):
        ratio = statistics.median(r["old_first_camera_mb"] / max(r[key], 0.1) for r in runs)
        print(f"  old whole-grid first camera / new {what} camera window: {ratio:.1f}x")
    ratio = statistics.median(r["old_import_growth_mb"] / r["upload_growth_mb"] for r in runs)
    print(f"  old import's peak growth / new upload's (above idle): {ratio:.1f}x")


if __name__ == "__main__":
    main()
