"""This data directory's file cache of stored DEM blobs, shared by the processes using it.

A blob is read from the database once per data directory and written here
(`<data_dir>/dem-cache`, created 0700), named by DEM id and content hash (of the blob and
its datum record, `content_sha256`; rows stored before issue 19 hash the upload), so a
name always means the same bytes; GDAL then reads only the tiles a window needs. The
datum record always comes from the DEM's row, never from a file here. The directory is
used only when it is a real directory (not a symbolic link) owned by this user with mode
0700, and files are opened without following links; otherwise blobs are kept in memory
(one warning logged). A file is checked before a process first uses it (its size, then
its sha256 against the row's), and removed when it fails that or any read. A new DEM's
file is written once its transaction commits. Past twice PITWATCH_DEM_CACHE_MB the least
recently used files are removed (every kind of file here counts). Any process may remove
a file at any time: readers fall back to the database (see `dem_cache`).
"""

from __future__ import annotations

import hashlib
import logging
import os
import re
import stat
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from sqlalchemy import event
from sqlalchemy.orm import Session, SessionTransaction

from app.config import get_settings
from app.geo.dem_store import record_suffix

_log = logging.getLogger(__name__)
_NAME = re.compile(r"^\d+-[0-9a-f]{64}\.tif$")
_PART_AGE_S = 3600.0  # a half-written file older than this was abandoned
_lock = threading.Lock()
_configured: list[Path | None] = [None]
_warned: set[Path] = set()
_verified: dict[Path, tuple[int, int, int]] = {}  # path -> (device, inode, size) checked


def configure(data_dir: Path) -> None:
    """Use `<data_dir>/dem-cache` (the app's settings; default: the environment's)."""
    _configured[0] = Path(data_dir).absolute() / "dem-cache"


def _unusable(d: Path, why: str) -> None:
    """Log once per directory that the file cache is off (blobs kept in memory)."""
    with _lock:
        if d in _warned:
            return
        _warned.add(d)
    _log.warning("DEM file cache %s unusable (%s): keeping DEM blobs in memory", d, why)


def cache_dir() -> Path | None:
    """This data directory's private directory of DEM blobs (None: unusable)."""
    d = _configured[0] or get_settings().data_dir.absolute() / "dem-cache"
    try:
        d.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.mkdir(d, 0o700)
            os.chmod(d, 0o700, follow_symlinks=False)  # whatever the umask
        except FileExistsError:
            pass
        st = os.lstat(d)
    except OSError as exc:
        _unusable(d, str(exc))
        return None
    if stat.S_ISLNK(st.st_mode) or not stat.S_ISDIR(st.st_mode):
        _unusable(d, "not a directory (a symbolic link is refused)")
        return None
    if st.st_uid != os.getuid() or stat.S_IMODE(st.st_mode) != 0o700:
        _unusable(d, "not this user's or not mode 0700")
        return None
    return d


def _remember(path: Path) -> None:
    """Mark a file this process wrote or checked as verified (by device, inode, size)."""
    st = os.lstat(path)
    with _lock:
        _verified[path] = (st.st_dev, st.st_ino, st.st_size)


def _write(d: Path, target: Path, content: bytes) -> None:
    """Write a file atomically (a new 0600 file in the same directory, then renamed)."""
    fd, tmp = tempfile.mkstemp(dir=d, suffix=".part")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(content)
        os.replace(tmp, target)  # replaces a link itself, never what it points at
    except OSError:
        Path(tmp).unlink(missing_ok=True)
        raise


def spill(name: str, blob: bytes) -> Path | None:
    """Keep a blob in the cache; its path, None if unusable."""
    d = cache_dir()
    if d is None:
        return None
    path = d / f"{name}.tif"
    try:
        _write(d, path, blob)
        _remember(path)
        prune(d, 2 * get_settings().dem_cache_mb * 1_048_576, keep=path)
    except OSError:
        return None
    return path


def _after_commit(session: Session) -> None:
    """Write the blobs of the DEMs the transaction that just committed stored."""
    for name, blob in session.info.pop("dem_spills", {}).items():
        spill(name, blob)


def _after_rollback(session: Session, previous: SessionTransaction) -> None:
    """Forget the blobs of a rolled-back transaction (nothing is written; a savepoint's
    rollback keeps them, the outer transaction may still commit)."""
    if previous.parent is None:
        session.info.pop("dem_spills", None)


def spill_on_commit(session: Session, name: str, blob: bytes) -> None:
    """Write a new DEM's blob once `session` commits (never for a rolled-back one)."""
    session.info.setdefault("dem_spills", {})[name] = blob
    if not session.info.get("dem_spill_hooks"):
        session.info["dem_spill_hooks"] = True
        event.listen(session, "after_commit", _after_commit)
        event.listen(session, "after_soft_rollback", _after_rollback)


def _matches(fd: int, sha: str, record: Any) -> bool:
    """Whether a file's bytes hash to `sha`: with the datum record, or alone (old rows)."""
    h = hashlib.sha256()
    while chunk := os.read(fd, 1_048_576):
        h.update(chunk)
    plain = h.hexdigest()
    h.update(record_suffix(record))
    return sha in (plain, h.hexdigest())


def spilled(name: str, size: int, sha: str, record: Any) -> Path | None:
    """A cached blob's path, checked (a regular file of `size` bytes; hashing to `sha`
    the first time this process sees it); None, the file removed, when it is not."""
    d = cache_dir()
    if d is None:
        return None
    path = d / f"{name}.tif"
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW)
    except FileNotFoundError:
        return None
    except OSError:  # a link, or unreadable
        drop(name)
        return None
    try:
        st = os.fstat(fd)
        ident = (st.st_dev, st.st_ino, st.st_size)
        with _lock:
            known = _verified.get(path) == ident
        ok = stat.S_ISREG(st.st_mode) and st.st_size == size
        if ok and not known:
            ok = _matches(fd, sha, record)
            if ok:
                with _lock:
                    _verified[path] = ident
        if ok:
            os.utime(fd)  # recently used: pruned last
    except OSError:
        ok = False
    finally:
        os.close(fd)
    if not ok:
        drop(name)
        return None
    return path


def drop(name: str) -> None:
    """Remove a blob from the cache."""
    d = cache_dir()
    if d is not None:
        path = d / f"{name}.tif"
        with _lock:
            _verified.pop(path, None)
        for f in (path, d / f"{name}.json"):  # .json: written by earlier versions
            f.unlink(missing_ok=True)


def drop_dem(dem_id: int) -> None:
    """Remove every cached blob of a DEM (whatever its content hash)."""
    d = cache_dir()
    if d is not None:
        for f in d.glob(f"{int(dem_id)}-*"):
            drop(f.name.split(".")[0])


def prune(d: Path, limit: int, keep: Path | None = None) -> None:
    """Remove what is not a blob (bar fresh half-written ones), then the least recently
    used blobs past `limit` bytes (never `keep`)."""
    files = []
    now = time.time()
    for entry in os.scandir(d):
        try:
            st = entry.stat(follow_symlinks=False)
        except OSError:
            continue
        path = Path(entry.path)
        part = entry.name.endswith(".part") and stat.S_ISREG(st.st_mode)
        if part and now - st.st_mtime < _PART_AGE_S:
            files.append((st.st_mtime, st.st_size, None))
        elif not _NAME.match(entry.name) or not stat.S_ISREG(st.st_mode):
            if not stat.S_ISDIR(st.st_mode):
                path.unlink(missing_ok=True)
        else:
            files.append((st.st_mtime, st.st_size, path))
    total = sum(size for _, size, _ in files)
    for _, size, f in sorted(files, key=lambda x: x[0]):
        if total <= limit:
            break
        if f is not None and f != keep:
            drop(f.stem)
            total -= size
