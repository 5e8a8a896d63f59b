"""HTML views of the OGC API documents (every value escaped with html.escape)."""

from __future__ import annotations

import json
from html import escape
from typing import Any

_STYLE = (
    "body{font-family:sans-serif;margin:1.5em;max-width:72em}table{border-collapse:collapse}"
    "td,th{border:1px solid #ccc;padding:.2em .5em;text-align:left;vertical-align:top}"
)


def _e(v: Any) -> str:
    """A value as escaped text (objects as JSON)."""
    if isinstance(v, dict | list):
        v = json.dumps(v, ensure_ascii=False)
    return escape("" if v is None else str(v), quote=True)


def _links(links: list[dict[str, Any]]) -> str:
    """A list of links."""
    rows = "".join(
        f'<li><a href="{_e(ln["href"])}">{_e(ln.get("title") or ln["rel"])}</a> '
        f"({_e(ln['rel'])}, {_e(ln.get('type'))})</li>"
        for ln in links
    )
    return f"<ul>{rows}</ul>"


def _page(title: str, body: str, links: list[dict[str, Any]]) -> str:
    """A whole page."""
    return (
        '<!doctype html><html><head><meta charset="utf-8">'
        f"<title>{_e(title)}</title><style>{_STYLE}</style></head><body>"
        f"<h1>{_e(title)}</h1>{body}<h2>Links</h2>{_links(links)}</body></html>"
    )


def _table(rows: list[dict[str, Any]], keys: list[str]) -> str:
    """Rows as a table with these columns."""
    head = "".join(f"<th>{_e(k)}</th>" for k in keys)
    body = "".join(
        "<tr>" + "".join(f"<td>{_e(r.get(k))}</td>" for k in keys) + "</tr>" for r in rows
    )
    return f"<table><tr>{head}</tr>{body}</table>"


def landing(doc: dict[str, Any]) -> str:
    """The landing page."""
    return _page(doc["title"], f"<p>{_e(doc['description'])}</p>", doc["links"])


def conformance(doc: dict[str, Any]) -> str:
    """The conformance classes."""
    rows = "".join(f"<li>{_e(c)}</li>" for c in doc["conformsTo"])
    return _page("Conformance", f"<ul>{rows}</ul>", [])


def _collection_row(c: dict[str, Any]) -> dict[str, Any]:
    """A collection's summary for a table."""
    items = next(ln["href"] for ln in c["links"] if ln["rel"] == "items")
    return {**c, "items": items, "crs": ", ".join(c["crs"])}


def collections(doc: dict[str, Any]) -> str:
    """The collections."""
    rows = []
    for c in doc["collections"]:
        items = next(ln["href"] for ln in c["links"] if ln["rel"] == "items")
        rows.append(
            f'<tr><td><a href="{_e(items)}">{_e(c["id"])}</a></td><td>{_e(c["title"])}</td>'
            f"<td>{_e(c['description'])}</td><td>{_e(', '.join(c['crs']))}</td></tr>"
        )
    head = "<tr><th>id</th><th>title</th><th>description</th><th>crs</th></tr>"
    return _page("Collections", f"<table>{head}{''.join(rows)}</table>", doc["links"])


def collection(doc: dict[str, Any]) -> str:
    """One collection."""
    keys = ["id", "title", "description", "geometryType", "crs", "storageCrs"]
    return _page(doc["title"], _table([_collection_row(doc)], keys), doc["links"])


def _feature_row(f: dict[str, Any]) -> dict[str, Any]:
    """A feature's properties with its id and geometry."""
    return {"id": f["id"], **f["properties"], "geometry": f["geometry"]}


def items(doc: dict[str, Any], title: str) -> str:
    """A page of features."""
    rows = [_feature_row(f) for f in doc["features"]]
    keys = list(dict.fromkeys(k for r in rows for k in r))
    info = (
        f"<p>{_e(doc['numberReturned'])} of {_e(doc['numberMatched'])} features, "
        f"at {_e(doc['timeStamp'])}</p>"
    )
    return _page(title, info + _table(rows, keys), doc["links"])


def item(doc: dict[str, Any], title: str) -> str:
    """One feature."""
    row = _feature_row(doc)
    body = "".join(f"<tr><th>{_e(k)}</th><td>{_e(v)}</td></tr>" for k, v in row.items())
    return _page(f"{title} {doc['id']}", f"<table>{body}</table>", doc["links"])
