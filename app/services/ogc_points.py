"""The point collections of the OGC API read in SQL: bbox, time, id order, a page and its
count (a point meets a lon/lat box exactly when its coordinates lie in the ranges)."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy import Select, and_, func, or_, select
from sqlalchemy.orm import Session

from app.config import Settings

Box = tuple[float, float, float, float]  # lon0, lat0, lon1, lat1
# PostgreSQL and SQLite take OFFSET as a signed 64-bit integer; no table is this long
MAX_OFFSET = 2**62


@dataclass(frozen=True)
class Prefilter:
    """What the database narrows: lon/lat boxes (two across the antimeridian), a time range."""

    boxes: tuple[Box, ...] | None = None
    start: datetime | None = None
    end: datetime | None = None

    def near(self, stmt: Select[Any], lon: Any, lat: Any) -> Select[Any]:
        """Rows whose point lies in one of the boxes (edges included, as shapely's intersects)."""
        if self.boxes is None:
            return stmt
        return stmt.where(
            or_(*(and_(lat >= b[1], lat <= b[3], lon >= b[0], lon <= b[2]) for b in self.boxes))
        )

    def during(self, stmt: Select[Any], start: Any, end: Any = None) -> Select[Any]:
        """Rows whose time [start, end] (end None: an instant; a NULL end: still open) meets
        the range."""
        end = start if end is None else end
        if self.end is not None:
            stmt = stmt.where(or_(start.is_(None), start <= self.end))
        if self.start is not None:
            stmt = stmt.where(or_(end.is_(None), end >= self.start))
        return stmt


@dataclass(frozen=True)
class PointTable:
    """A table of points: its model, columns and how a row becomes an item."""

    model: Any
    lon: Any
    lat: Any
    where: Callable[[Settings], list[Any]]  # the rows the collection holds
    item: Callable[[Any], Any]  # a row as an ogc_collections.Item
    start: Any = None  # the time columns (None: not temporal)
    end: Any = None

    def select(self, settings: Settings, pre: Prefilter) -> Select[Any]:
        """The collection's rows that pass the prefilter (unordered)."""
        stmt = pre.near(select(self.model).where(*self.where(settings)), self.lon, self.lat)
        return stmt if self.start is None else pre.during(stmt, self.start, self.end)

    def rows(
        self, s: Session, settings: Settings, fid: int | None, pre: Prefilter
    ) -> Iterable[Any]:
        """Every item in id order, or the one with id `fid`."""
        stmt = self.select(settings, pre)
        stmt = stmt.where(self.model.id == fid) if fid is not None else stmt.order_by(self.model.id)
        for row in s.scalars(stmt):
            yield self.item(row)

    def page(
        self, s: Session, settings: Settings, pre: Prefilter, offset: int, limit: int
    ) -> tuple[list[Any], int]:
        """One page of items in id order and how many match in all."""
        stmt = self.select(settings, pre)
        total = s.scalar(select(func.count()).select_from(stmt.subquery())) or 0
        if offset >= total:
            return [], total
        rows = s.scalars(stmt.order_by(self.model.id).offset(min(offset, MAX_OFFSET)).limit(limit))
        return [self.item(r) for r in rows], total

    def bounds(self, s: Session, settings: Settings) -> Box | None:
        """The lon/lat bounds of the collection's points (None when it has none)."""
        sub = self.select(settings, Prefilter()).subquery()
        lon, lat = sub.c[self.lon.key], sub.c[self.lat.key]
        row = s.execute(select(func.min(lon), func.min(lat), func.max(lon), func.max(lat))).one()
        return None if row[0] is None else (row[0], row[1], row[2], row[3])
