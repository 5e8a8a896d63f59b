"""Import direction of app/ (DESIGN.md §1): every layer imports only what lies below it.

The test reads every module under app/ as an AST (imports inside functions and
`if TYPE_CHECKING:` blocks count too) and names each import that runs the wrong way:

- `app.geo` imports nothing of the app but `app.geo`, and no FastAPI or SQLAlchemy;
- `app.rules` imports only `app.rules` and `app.geo` (PNPoly), and no FastAPI or SQLAlchemy;
- `app.services` never imports FastAPI, Starlette, `app.api`, `app.main` or the programs;
- `app.db` imports only `app.db`, `app.errors`, `app.config` and the vocabulary
  `app.rules.kinds`;
- `app.errors` and `app.config` are leaves;
- no `app.api` module imports a router (a module that defines `router = APIRouter(...)`)
  but itself; shared request and answer types live in the api's shared modules;
- `app.api` reaches the database through services: of `app.db` only `app.db.ready`
  (outage errors and the readiness probe);
- `app.api` runs no queries: nothing of SQLAlchemy but `sqlalchemy.orm` (the Session type;
  no statements, no `sqlalchemy.exc`: database errors are retried in services), and no
  `.execute` / `.scalars` / `.get` / ... on a session;
- `app.main`, `app.cli`, `app.demo` and `app.detect` are programs and may import anything.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

APP = Path(__file__).resolve().parents[1] / "app"
PROGRAMS = ("app", "app.main", "app.cli", "app.demo", "app.detect")
PURE_BANNED = ("fastapi", "starlette", "sqlalchemy", "alembic")
WEB = ("fastapi", "starlette")
QUERY_METHODS = frozenset(
    {
        "execute",
        "scalars",
        "scalar",
        "query",
        "get",
        "add",
        "add_all",
        "delete",
        "merge",
        "flush",
        "refresh",
        "connection",
        "exec_driver_sql",
    }
)
SESSION_TYPES = frozenset({"DB", "Session"})
SESSION_NAMES = frozenset({"db", "session"})


def _under(name: str, *packages: str) -> bool:
    """Whether the dotted name is one of the packages or inside one."""
    return any(name == p or name.startswith(p + ".") for p in packages)


def module_name(path: Path) -> str:
    """The dotted module name of a file under app/."""
    parts = path.relative_to(APP.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def layer_of(module: str) -> str:
    """The layer a module belongs to (`program` may import anything)."""
    for layer in ("geo", "rules", "services", "db", "api"):
        if _under(module, f"app.{layer}"):
            return layer
    if module in ("app.errors", "app.config"):
        return "leaf"
    if _under(module, *PROGRAMS[1:]) or module == "app":
        return "program"
    raise AssertionError(f"{module} belongs to no layer: place it in DESIGN.md §1 and here")


def imports(
    tree: ast.Module, module: str, is_package: bool, modules: set[str]
) -> list[tuple[int, str]]:
    """(line, imported module) of every import; `from p import m` counts as p.m when
    p.m is a module."""
    out: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.extend((node.lineno, a.name) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                pkg = module.split(".") if is_package else module.split(".")[:-1]
                pkg = pkg[: len(pkg) - (node.level - 1)]
                base = ".".join([*pkg, base] if base else pkg)
            subs = [f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in modules]
            out.extend((node.lineno, s) for s in subs)
            if len(subs) < len(node.names):
                out.append((node.lineno, base))
    return out


def is_router(tree: ast.Module) -> bool:
    """Whether the module defines `router = APIRouter(...)` at its top level."""
    for node in tree.body:
        if isinstance(node, ast.Assign | ast.AnnAssign) and isinstance(node.value, ast.Call):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            func = node.value.func
            name = func.id if isinstance(func, ast.Name) else getattr(func, "attr", "")
            if name == "APIRouter" and any(
                isinstance(t, ast.Name) and t.id == "router" for t in targets
            ):
                return True
    return False


def _annotation_names(node: ast.expr | None) -> set[str]:
    """Every bare or dotted name in an annotation."""
    if node is None:
        return set()
    return {n.id for n in ast.walk(node) if isinstance(n, ast.Name)} | {
        n.attr for n in ast.walk(node) if isinstance(n, ast.Attribute)
    }


def session_calls(tree: ast.Module) -> list[tuple[int, str]]:
    """(line, `name.method`) of every query-like call on a session."""
    names = set(SESSION_NAMES)
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            args = [*node.args.posonlyargs, *node.args.args, *node.args.kwonlyargs]
            names |= {a.arg for a in args if _annotation_names(a.annotation) & SESSION_TYPES}
    out = []
    for node in ast.walk(tree):
        f = node.func if isinstance(node, ast.Call) else None
        if (
            isinstance(f, ast.Attribute)
            and f.attr in QUERY_METHODS
            and isinstance(f.value, ast.Name)
            and f.value.id in names
        ):
            out.append((node.lineno, f"{f.value.id}.{f.attr}"))
    return out


def _rule(layer: str, target: str) -> str | None:
    """Why `layer` may not import `target`, or None when it may."""
    if layer == "geo" and (_under(target, "app") and not _under(target, "app.geo")):
        return "app/geo imports nothing of the app but app.geo"
    if layer == "rules" and _under(target, "app") and not _under(target, "app.rules", "app.geo"):
        return "app/rules imports only app.rules and app.geo"
    if layer in ("geo", "rules") and _under(target, *PURE_BANNED):
        return f"app/{layer} is pure: no FastAPI, Starlette, SQLAlchemy"
    if layer == "services" and _under(target, *WEB, "app.api", *PROGRAMS[1:]):
        return "app/services never imports FastAPI, Starlette, app.api or a program"
    db_ok = ("app.db", "app.errors", "app.config", "app.rules.kinds")
    if layer == "db" and (
        _under(target, *WEB) or (_under(target, "app") and not _under(target, *db_ok))
    ):
        return "app/db imports only app.db, app.errors, app.config and app.rules.kinds"
    if layer == "leaf" and _under(target, "app") and target not in ("app.errors", "app.config"):
        return "app.errors and app.config import nothing of the app"
    if layer == "api" and _under(target, *PROGRAMS[1:]):
        return "app/api imports no program"
    if layer == "api" and _under(target, "app.db") and not _under(target, "app.db.ready"):
        return (
            "app/api reaches the database through services (of app.db only app.db.ready: "
            "outage errors and the readiness probe)"
        )
    if layer == "api" and _under(target, "sqlalchemy.exc"):
        return "app/api handles no database errors: retrying them is a service's work"
    if layer == "api" and _under(target, "sqlalchemy") and not _under(target, "sqlalchemy.orm"):
        return "app/api runs no queries: of SQLAlchemy only sqlalchemy.orm (the Session type)"
    return None


def check(
    module: str, source: str, modules: set[str], routers: set[str], is_package: bool = False
) -> list[str]:
    """Every import of `module` that breaks the direction, as 'module:line: import x: why'."""
    tree = ast.parse(source)
    layer = layer_of(module)
    if layer == "program":
        return []
    found = []
    for line, target in imports(tree, module, is_package, modules):
        why = _rule(layer, target)
        if why is None and layer == "api" and target in routers - {module}:
            why = (
                "no router imports another router, nor does a shared api module "
                "(shared types: app/api/params.py, schemas.py)"
            )
        if why:
            found.append(f"{module}:{line}: import {target}: {why}")
    if layer == "api":
        found.extend(
            f"{module}:{line}: {call}(...): app/api runs no queries (a service does)"
            for line, call in session_calls(tree)
        )
    return found


def _app() -> dict[str, tuple[Path, str]]:
    """Every module under app/: name -> (path, source)."""
    return {module_name(p): (p, p.read_text()) for p in sorted(APP.rglob("*.py"))}


def test_every_module_belongs_to_a_layer() -> None:
    """A new package under app/ must be placed in DESIGN.md §1 (and here) first."""
    assert len(_app()) > 50
    for name in _app():
        layer_of(name)


def test_imports_follow_the_layers() -> None:
    """No module under app/ imports against DESIGN.md §1's direction."""
    mods = _app()
    routers = {
        m for m, (_, src) in mods.items() if _under(m, "app.api") and is_router(ast.parse(src))
    }
    assert {"app.api.mines", "app.api.zones", "app.api.alarms"} <= routers
    found = [
        v
        for m, (path, src) in mods.items()
        for v in check(m, src, set(mods), routers, path.name == "__init__.py")
    ]
    assert not found, "imports against DESIGN.md §1:\n" + "\n".join(found)


MODULES = {"app.api.mines", "app.api.zones", "app.api.params", "app.geo.pnpoly", "app.db.models"}
ROUTERS = {"app.api.mines", "app.api.zones"}
BREAKS = [
    ("app.geo.x", "from app.db.models import Mine", "app/geo imports nothing"),
    ("app.geo.x", "import app.errors", "app/geo imports nothing"),
    ("app.geo.x", "def f():\n    import sqlalchemy\n", "app/geo is pure"),
    ("app.rules.x", "from app.services import mines", "app/rules imports only"),
    (
        "app.rules.x",
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import app.db",
        "only",
    ),
    ("app.rules.x", "from fastapi import HTTPException", "app/rules is pure"),
    ("app.services.x", "from fastapi import HTTPException", "never imports FastAPI"),
    ("app.services.x", "from starlette.requests import Request", "never imports FastAPI"),
    ("app.services.x", "def f():\n    from app.api.params import Id\n", "never imports"),
    ("app.db.x", "from app.services.mines import get_mine", "app/db imports only"),
    ("app.db.x", "from app.rules.relations import Area", "app/db imports only"),
    ("app.db.x", "from app.geo import pnpoly", "app/db imports only"),
    ("app.errors", "from app.db import models", "import nothing of the app"),
    ("app.api.zones", "from app.api.mines import Geometry", "no router imports another"),
    ("app.api.zones", "from app.api import mines", "no router imports another"),
    ("app.api.zones", "from . import mines", "no router imports another"),
    ("app.api.x", "from sqlalchemy import select", "runs no queries"),
    ("app.api.x", "import sqlalchemy as sa", "runs no queries"),
    ("app.api.x", "from sqlalchemy.sql import text", "runs no queries"),
    ("app.api.x", "from sqlalchemy.exc import IntegrityError", "handles no database errors"),
    ("app.api.x", "def f(db):\n    return db.execute(1)\n", "db.execute"),
    ("app.api.x", "def f(db):\n    db.connection().exec_driver_sql('x')\n", "db.connection"),
    ("app.api.x", "from app.db.lookup import get_or_404", "through services"),
    ("app.api.x", "from app.db import models", "through services"),
    ("app.api.x", "from app.api.mines import Geometry", "nor does a shared api module"),
    ("app.api.x", "def f(s: DB):\n    return s.scalars(1)\n", "s.scalars"),
    ("app.api.x", "def f(s: Session):\n    return s.get(Mine, 1)\n", "s.get"),
    ("app.api.x", "async def f(session):\n    session.query(Mine)\n", "session.query"),
]
FINE = [
    ("app.geo.x", "from app.geo.pnpoly import Rings\nimport numpy"),
    ("app.rules.x", "from app.geo.pnpoly import Rings\nfrom app.rules.kinds import Relation"),
    ("app.services.x", "from sqlalchemy import select\nfrom app.db.models import Mine"),
    ("app.db.x", "from app.errors import InvalidError\nfrom app.rules.kinds import AlarmStatus"),
    ("app.api.zones", "from app.api.params import Paging\nfrom sqlalchemy.orm import Session"),
    ("app.api.health", "from app.db.ready import DatabaseProbe"),
    ("app.api.x", "def f(db):\n    db.commit()\n    data = {}\n    data.get(1)\n"),
    ("app.cli", "from app.api.mines import router\nfrom sqlalchemy import select"),
    ("app.demo.run", "from app.api import mines\nimport fastapi"),
]


@pytest.mark.parametrize(("module", "source", "expected"), BREAKS)
def test_each_rule_fires(module: str, source: str, expected: str) -> None:
    """The checker names a forbidden import (so the layer test can fail)."""
    found = check(module, source, MODULES, ROUTERS)
    assert len(found) == 1, found
    assert expected in found[0]
    assert found[0].startswith(f"{module}:")


@pytest.mark.parametrize(("module", "source"), FINE)
def test_allowed_imports_pass(module: str, source: str) -> None:
    """Imports along the direction are not reported."""
    assert check(module, source, MODULES, ROUTERS) == []


def test_unplaced_package_is_refused() -> None:
    """A module outside every layer is an error, not silently allowed."""
    with pytest.raises(AssertionError, match="belongs to no layer"):
        layer_of("app.incidents.core")
