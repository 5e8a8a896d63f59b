"""datum transformations stored with DEMs, mines and zones; site transformations

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-16
"""

from __future__ import annotations

import json

import sqlalchemy as sa
from alembic import op

import app.db.base

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None


def _dem_links(bind: sa.engine.Connection) -> None:
    """Record the transformation of each stored DEM where the datum policy accepts it.

    A DEM the policy refuses (a ballpark-only datum) is left without one: using it is then
    a clear 409 asking for the site's transformation, not a silent 100 m error.
    """
    from affine import Affine
    from pyproj import CRS

    from app.geo.datums import link_for
    from app.geo.dem import outline
    from app.geo.errors import GeoError

    rows = bind.execute(sa.text("SELECT id, crs_wkt, transform, width, height FROM dems"))
    for dem_id, wkt, transform, width, height in rows.fetchall():
        t = transform if isinstance(transform, list) else json.loads(transform)
        try:
            link = link_for(CRS.from_wkt(wkt), *outline(Affine(*t[:6]), (height, width)))
        except GeoError:
            continue
        bind.execute(
            sa.text("UPDATE dems SET datum_transformation = :r WHERE id = :i"),
            {"r": json.dumps(link.record()), "i": dem_id},
        )


def upgrade() -> None:
    op.create_table(
        "site_transformations",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=100), nullable=False),
        sa.Column("description", sa.Text(), nullable=False),
        sa.Column("towgs84", sa.JSON(), nullable=True),
        sa.Column("convention", sa.String(length=20), nullable=True),
        sa.Column("pipeline", sa.Text(), nullable=True),
        sa.Column("accuracy_m", sa.Float(), nullable=True),
        sa.Column("created_by", sa.String(length=160), nullable=False),
        sa.Column("created_at", app.db.base.UTCDateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_site_transformations")),
        sa.UniqueConstraint("name", name=op.f("uq_site_transformations_name")),
    )
    for table in ("dems", "mines", "restricted_zones"):
        with op.batch_alter_table(table, schema=None) as batch_op:
            batch_op.add_column(sa.Column("datum_transformation", sa.JSON(), nullable=True))
    from pyproj import CRS

    from app.geo.datums import link_for

    none = link_for(CRS.from_epsg(4326), [0.0], [0.0]).record()
    bind = op.get_bind()
    for table in ("mines", "restricted_zones"):
        bind.execute(
            sa.text(
                f"UPDATE {table} SET datum_transformation = :r "  # noqa: S608
                "WHERE source_crs = 'EPSG:4326'"
            ),
            {"r": json.dumps(none)},
        )
    _dem_links(bind)


def downgrade() -> None:
    for table in ("restricted_zones", "mines", "dems"):
        with op.batch_alter_table(table, schema=None) as batch_op:
            batch_op.drop_column("datum_transformation")
    op.drop_table("site_transformations")
