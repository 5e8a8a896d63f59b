"""The dashboard's language catalogues (static/i18n/en.json, zh-CN.json), without a browser:
both valid flat JSON with the same keys and no duplicates or empty values; every key the
code and the page use exists; the Chinese is Chinese; every wire value of the vocabulary
has its label; the server texts drawn on pictures stay language-neutral; no browser-locale
time formats."""

from __future__ import annotations

import json
import re
from typing import Any

import pytest

from app.rules import kinds
from tests.conftest import ROOT

STATIC = ROOT / "static"
LANGS = ("en", "zh-CN")
CJK = re.compile(r"[\u3400-\u9fff\uf900-\ufaff]")
PLACEHOLDER = re.compile(r"\{(\w+)\}")
# zh-CN values that rightly have no Chinese: a language's own name, brand and protocol
# names, units and symbols (a value made only of placeholders, digits and punctuation, like
# "{cls} {relation} {at}" or "#", needs no entry here)
NOT_CHINESE = {
    "lang.en",  # "English": the switch names each language in that language
}
NOT_CHINESE_VALUES = re.compile(
    r"^(PitWatch|API|Webhook|GeoJSON|CSV|JSON|PDF|HTML|PNG|RMS|px|m|km|s)$"
)


def _load(lang: str) -> dict[str, str]:
    """A catalogue, refusing duplicate keys (json.loads would keep the last silently)."""

    def pairs(items: list[tuple[str, Any]]) -> dict[str, Any]:
        seen: dict[str, Any] = {}
        for k, v in items:
            assert k not in seen, f"{lang}.json: key {k!r} twice"
            seen[k] = v
        return seen

    data = json.loads(
        (STATIC / "i18n" / f"{lang}.json").read_text("utf-8"), object_pairs_hook=pairs
    )
    assert isinstance(data, dict)
    return data


@pytest.fixture(scope="module")
def cats() -> dict[str, dict[str, str]]:
    """Both catalogues."""
    return {lang: _load(lang) for lang in LANGS}


def _texts(c: dict[str, str]) -> dict[str, str]:
    """The entries that are texts (keys starting with `_` mark sections)."""
    return {k: v for k, v in c.items() if not k.startswith("_")}


def test_catalogues_are_flat_with_the_same_keys_and_no_empty_values(cats) -> None:  # type: ignore[no-untyped-def]
    en, zh = cats["en"], cats["zh-CN"]
    assert list(k for k in en if k.startswith("_")) == list(k for k in zh if k.startswith("_"))
    assert set(en) == set(zh), {"only en": set(en) - set(zh), "only zh-CN": set(zh) - set(en)}
    for lang, c in cats.items():
        for k, v in c.items():
            assert isinstance(v, str) and v.strip(), f"{lang}: {k} is empty or not a string"
            assert re.fullmatch(r"[A-Za-z0-9_.\-]+", k), f"{lang}: odd key {k!r}"
    # the same placeholders in both languages (a missing {n} would show a wrong number)
    for k in _texts(en):
        assert set(PLACEHOLDER.findall(en[k])) == set(PLACEHOLDER.findall(zh[k])), k


def test_every_key_the_code_and_the_page_use_exists(cats) -> None:  # type: ignore[no-untyped-def]
    en = cats["en"]
    literal = re.compile(r"(?<![\w.$])t\(\s*([\"'])([^\"'`]+)\1")
    template = re.compile(r"(?<![\w.$])(?:t|has)\(\s*`([^`$]*)\$\{")
    used: dict[str, str] = {}
    prefixes: dict[str, str] = {}
    for js in sorted((STATIC / "js").glob("*.js")):
        src = js.read_text("utf-8")
        for m in literal.finditer(src):
            used.setdefault(m.group(2), js.name)
        for m in template.finditer(src):
            prefixes.setdefault(m.group(1), js.name)
    html = (STATIC / "index.html").read_text("utf-8")
    for m in re.finditer(r"data-i18n(?:-[a-z-]+)?=\"([^\"]+)\"", html):
        used.setdefault(m.group(1), "index.html")
    assert len(used) > 150  # the scan found the page's and the modules' keys
    missing = {k: where for k, where in used.items() if k not in en}
    assert not missing, missing
    # a key built at run time (`role.${r}`) has at least one entry under its prefix
    assert "role." in prefixes and "map.health." in prefixes, prefixes
    bare = {p: where for p, where in prefixes.items() if p and not any(k.startswith(p) for k in en)}
    assert not bare, bare


def test_chinese_values_are_chinese(cats) -> None:  # type: ignore[no-untyped-def]
    zh = _texts(cats["zh-CN"])
    assert len(zh) > 200
    latin_only = {}
    for k, v in zh.items():
        rest = PLACEHOLDER.sub("", v)
        if CJK.search(v) or k in NOT_CHINESE or NOT_CHINESE_VALUES.match(rest.strip()):
            continue
        if not re.search(r"[A-Za-z]", rest):  # placeholders, digits and signs only
            continue
        latin_only[k] = v
    assert not latin_only, latin_only
    # and the chosen words for the wire codes a supervisor reads most
    want = {
        "code.cross_border": "越界开采",
        "code.restricted_zone": "禁采区",
        "code.near_boundary": "临近边界",
        "code.open": "待处理",
        "code.acknowledged": "已确认",
        "code.resolved": "已处置",
        "code.confirmed": "属实",
        "code.false_positive": "误报",
        "code.expired_licence": "许可证过期",
    }
    assert {k: zh[k] for k in want} == want


def _vocabulary_values() -> set[str]:
    """Every value of GET /api/v1/vocabulary, detection statuses and incident levels too."""
    out: set[str] = set()
    for group in kinds.vocabulary().values():
        for term in group:
            out.add(term if isinstance(term, str) else term["value"])
    out |= {m.value for m in kinds.DetectionStatus}
    out |= {m.value for m in kinds.AlarmStatus}  # incidents share them
    out |= {"warning", "violation"}  # incident levels
    return out


def test_every_vocabulary_value_has_a_code_label(cats) -> None:  # type: ignore[no-untyped-def]
    values = _vocabulary_values()
    assert {"cross_border", "false_positive", "alarm.raised", "located"} <= values
    for lang, c in cats.items():
        missing = sorted(v for v in values if f"code.{v}" not in c)
        assert not missing, (lang, missing)
    # English reads as the server's own labels (the API and the dashboard agree)
    en = cats["en"]
    differ = {v: (en[f"code.{v}"], kinds.LABELS[v]) for v in values if v in kinds.LABELS}
    assert all(a == b for a, b in differ.values()), differ


def test_server_texts_drawn_on_pictures_have_no_english_prose() -> None:
    """The evidence caption and the calibration reports carry identifiers, numbers and units
    only: the words are the dashboard's (a catalogue), never drawn into a picture."""
    prose = re.compile(r"\b(of|per|red|dropped|used|rejected|outlier|reference|coverage|alarm)\b")
    for path in (ROOT / "app/services/evidence.py", ROOT / "app/geo/calib_report.py"):
        src = path.read_text("utf-8")
        drawn = re.findall(r"_text\(\s*img,\s*(f?\"[^\"]*\")", src)
        drawn += re.findall(r"(?:label|stamp) = (f?\"[^\"]*\")", src)
        assert drawn, path
        for s in drawn:
            assert not prose.search(re.sub(r"\{[^}]*\}", "", s)), (path.name, s)


def test_the_dashboard_has_no_toLocaleString(cats) -> None:  # type: ignore[no-untyped-def]
    """Times go through when() (the site's zone, ISO style): no browser-locale formats."""
    for js in (STATIC / "js").glob("*.js"):
        src = js.read_text("utf-8")
        assert not re.search(r"toLocale(Date|Time)?String\(", src), js.name
