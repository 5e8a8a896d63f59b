"""The DEM blob file cache (issue 19 review): it lives in the data directory and refuses
links and foreign directories; a damaged file is replaced from the database, never a 409;
a rolled-back upload leaves no file and pruning removes every kind of stray file; a
camera's window is capped at 4 M cells."""

from __future__ import annotations

import logging
import os
import stat
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from pyproj import Transformer
from sqlalchemy import create_engine, select
from sqlalchemy.orm import Session

from app.db.models import DemBlob
from app.services import dem_cache, dem_files, dems
from tests.test_dem_store import CELL, LAT, LON, X0, Y0, _terrain, _tiff, _upload

SHA = "a" * 64


@pytest.fixture
def session(db_url: str, client: TestClient) -> Iterator[Session]:
    """A session on the test app's database (the app configured the cache directory)."""
    engine = create_engine(db_url)
    with Session(engine) as s:
        yield s
    engine.dispose()


@pytest.fixture
def restore() -> Iterator[None]:
    """Put back the configured cache directory after a test that changes it."""
    before = dem_files._configured[0]
    yield
    dem_files._configured[0] = before


def _clear_process_cache() -> None:
    """Empty this process's DEM cache (as a fresh process)."""
    with dem_cache._lock:
        dem_cache._entries.clear()
        dem_cache._held[0] = 0


def test_cache_is_in_the_data_dir_and_refuses_links(
    tmp_path: Path, restore: None, caplog: pytest.LogCaptureFixture
) -> None:
    dem_files.configure(tmp_path / "data")
    d = dem_files.cache_dir()
    assert d == (tmp_path / "data" / "dem-cache").absolute()
    assert stat.S_IMODE(os.lstat(d).st_mode) == 0o700
    # a link to another 0700 directory of ours is refused: nothing written or pruned there
    victim = tmp_path / "victim"
    victim.mkdir(mode=0o700)
    for f in (f"1-{SHA}.tif", "keep.tif", "keep.json"):
        (victim / f).write_bytes(b"precious")
    (tmp_path / "d2").mkdir()
    (tmp_path / "d2" / "dem-cache").symlink_to(victim)
    dem_files.configure(tmp_path / "d2")
    with caplog.at_level(logging.WARNING, "app.services.dem_files"):
        assert dem_files.cache_dir() is None
        assert dem_files.spill(f"2-{SHA}", b"x" * 10) is None
        dem_files.drop(f"1-{SHA}")
        dem_files.drop_dem(1)
    assert sorted(p.name for p in victim.iterdir()) == sorted(
        [f"1-{SHA}.tif", "keep.tif", "keep.json"]
    )
    assert sum("unusable" in r.message for r in caplog.records) == 1  # warned once
    # a directory others can read is refused too
    (tmp_path / "d3" / "dem-cache").mkdir(parents=True, mode=0o755)
    os.chmod(tmp_path / "d3" / "dem-cache", 0o755)
    dem_files.configure(tmp_path / "d3")
    assert dem_files.cache_dir() is None
    # a link inside the cache is not followed: removed, its target untouched
    dem_files.configure(tmp_path / "data")
    (d / f"3-{SHA}.tif").symlink_to(victim / "keep.tif")
    assert dem_files.spilled(f"3-{SHA}", 8, SHA, None) is None
    assert not os.path.lexists(d / f"3-{SHA}.tif")
    assert (victim / "keep.tif").read_bytes() == b"precious"


@pytest.mark.parametrize("damage", ["in_place", "replaced", "truncated"])
def test_damaged_cache_file_is_replaced_from_the_database(
    client: TestClient, session: Session, damage: str
) -> None:
    """A cached blob damaged under a reader (in place, so this process thinks it checked
    it; replaced by other bytes of the same size; truncated) is removed and the window
    read from the database: the source's cells, and the file written afresh."""
    src = _terrain(1024)
    body = _upload(client, _tiff(src))
    path = dem_files.cache_dir() / f"{body['id']}-{body['sha256']}.tif"
    blob = bytes(session.scalar(select(DemBlob.data).where(DemBlob.dem_id == body["id"])))
    assert path.read_bytes() == blob  # written once the upload committed
    lon, lat = Transformer.from_crs("EPSG:32632", "EPSG:4326", always_xy=True).transform(
        X0 + 5000, Y0 - 5000
    )
    _clear_process_cache()
    if damage == "in_place":
        dem_cache.get_window(session, body["id"], lat, lon, 10.0)  # checked, path held
        with open(path, "r+b") as f:
            f.write(b"\0" * len(blob))
    elif damage == "replaced":
        path.unlink()
        path.write_bytes(bytes(reversed(blob)))
    else:
        path.write_bytes(blob[: len(blob) // 3])
    win = dem_cache.get_window(session, body["id"], lat, lon, 800.0)
    t = win.transform
    c0, r0 = round((t.c - X0) / CELL), round((Y0 - t.f) / CELL)
    rows, cols = win.shape
    assert rows > 100 and np.array_equal(win.heights, src[r0 : r0 + rows, c0 : c0 + cols])
    assert path.read_bytes() == blob
    _clear_process_cache()
    path.write_bytes(b"junk")  # the whole grid as well
    assert np.array_equal(dem_cache.get_grid(session, body["id"]).heights, src)


def test_rolled_back_upload_leaves_no_file_and_prune_takes_strays(
    client: TestClient, session: Session
) -> None:
    payload = _tiff(_terrain(256))
    dem = dems.create_dem(session, "gone", payload, "g.tif", None, "test")
    name = f"{dem.id}-{dem.sha256}.tif"
    d = dem_files.cache_dir()
    assert d is not None and not (d / name).exists()  # not before the commit
    session.rollback()
    assert not (d / name).exists()
    dem = dems.create_dem(session, "kept", payload, "k.tif", None, "test")
    name = f"{dem.id}-{dem.sha256}.tif"
    with pytest.raises(ValueError), session.begin_nested():  # a savepoint's rollback
        raise ValueError
    session.commit()
    assert (d / name).exists()
    # stray files of every kind go; a fresh half-written one stays
    for stray in ("1-abc.json", f"7-{SHA}.json", "notes.txt", "old.part", "new.part"):
        (d / stray).write_bytes(b"x")
    past = time.time() - 7200
    os.utime(d / "old.part", (past, past))
    (d / f"8-{SHA}.tif").symlink_to(d / name)
    dem_files.prune(d, 10**12)
    assert sorted(p.name for p in d.iterdir()) == sorted([name, "new.part"])


def test_camera_window_is_capped_at_4m_cells(client: TestClient, session: Session) -> None:
    """A 12 km radius on a 10 m DEM is 5.8 M cells natively: the default reads the 1:2
    overview, whose cells are the 2 x 2 block averages."""
    src = _terrain(4096)
    body = _upload(client, _tiff(src))
    assert dem_cache.WINDOW_CELLS == 4_000_000
    win = dem_cache.get_window(session, body["id"], LAT, LON, 12_000.0)
    rows, cols = win.shape
    assert rows * cols <= 4_000_000 and win.transform.a == 2 * CELL
    t = win.transform
    c0, r0 = round((t.c - X0) / CELL), round((Y0 - t.f) / CELL)
    block = src[r0 : r0 + 2 * rows, c0 : c0 + 2 * cols].astype(np.float64)
    expect = block.reshape(rows, 2, cols, 2).mean(axis=(1, 3))
    assert np.abs(win.heights - expect).max() < 0.01
