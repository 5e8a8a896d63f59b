"""The rings of a stored WGS84 GeoJSON Polygon or MultiPolygon, as vertex arrays."""

from __future__ import annotations

from typing import Any

import numpy as np


def geojson_polygons(geojson: dict[str, Any]) -> list[list[np.ndarray]]:
    """Each polygon's rings ((k, 2) arrays, shell first, then holes)."""
    polys = [geojson["coordinates"]] if geojson["type"] == "Polygon" else geojson["coordinates"]
    return [[np.asarray(r, float) for r in p] for p in polys]


def geojson_rings(geojson: dict[str, Any]) -> list[np.ndarray]:
    """Every ring of every polygon, in order."""
    return [r for p in geojson_polygons(geojson) for r in p]
