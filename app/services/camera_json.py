"""The camera model's JSON, derived from the geo dataclasses (app/geo/camera.py and
app/geo/calibration.py), which are the only place its fields and bounds are declared.

- `model_of(dc)` is the pydantic model of a dataclass: the same field names, defaults and
  bounds (annotated_types in the dataclass's annotations), `doc(...)` as the description,
  tuples as JSON arrays, a union of tagged dataclasses (an `init=False` Literal field
  `model`) discriminated by that tag; every float finite and not subnormal; unknown fields
  refused. Validating also builds the dataclass (`.geo`), so its `__post_init__` checks
  (increasing zooms, at most 5 distortion coefficients) are the API's too.
- `dump` is the stored and answered form of a dataclass; `load` validates a stored version
  on read (409 naming the camera, the version and the field when it no longer parses);
  `new_version` validates a version about to be stored (422 naming the field).
"""

from __future__ import annotations

import copy
import dataclasses
import sys
import threading
import types
import weakref
from typing import Annotated, Any, ClassVar, Self, Union, get_args, get_origin, get_type_hints

from annotated_types import DocInfo
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    TypeAdapter,
    ValidationError,
    create_model,
    model_validator,
)

from app.errors import ConflictError, InvalidError
from app.geo.calibration import Calibration, FovTable
from app.geo.camera import Intrinsics, LinearZoom, ZoomTable

TAG = "model"  # the field that tells the intrinsics models apart


class GeoModel(BaseModel):
    """A body derived from a geo dataclass; `.geo` is the dataclass it validated into."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    __geo__: ClassVar[type | None] = None
    _geo: Any = PrivateAttr(default=None)

    @model_validator(mode="after")
    def _build(self) -> Self:
        """Build the dataclass: its own invariants refuse the body as a value error."""
        dc = type(self).__geo__
        if dc is not None:
            kw = {f.name: _to_geo(getattr(self, f.name)) for f in dataclasses.fields(dc) if f.init}
            self._geo = dc(**kw)
        return self

    @property
    def geo(self) -> Any:
        """The validated dataclass."""
        return self._geo


def _to_geo(v: Any) -> Any:
    """A validated value as the dataclasses hold it (models -> dataclasses, lists -> tuples)."""
    if isinstance(v, GeoModel):
        return v.geo
    if isinstance(v, list | tuple):
        return tuple(_to_geo(x) for x in v)
    return v


def normal_float(value: float) -> float:
    """Refuse a subnormal float (0 < |x| < 2.2e-308): no measurement is that small."""
    if value != 0 and abs(value) < sys.float_info.min:
        raise ValueError(f"{value!r} is subnormal (nonzero but under 2.2e-308 in magnitude)")
    return value


def _tag_of(dc: Any) -> str | None:
    """The tag value of a tagged dataclass (its init=False `model` Literal), else None."""
    if not dataclasses.is_dataclass(dc):
        return None
    f = next((f for f in dataclasses.fields(dc) if f.name == TAG and not f.init), None)
    return f.default if f is not None else None  # type: ignore[return-value]


def _split(tp: Any) -> tuple[Any, list[Any]]:
    """(inner type, Annotated metadata)."""
    if get_origin(tp) is Annotated:
        inner, *meta = get_args(tp)
        return inner, meta
    return tp, []


def _wire_type(tp: Any) -> Any:
    """The pydantic type of a dataclass annotation."""
    inner, meta = _split(tp)
    meta = [m for m in meta if not isinstance(m, DocInfo)]
    origin = get_origin(inner)
    if inner is float:  # bounds first, so that the JSON schema states them
        return Annotated[float, *meta, AfterValidator(normal_float)]
    if dataclasses.is_dataclass(inner):
        out: Any = model_of(inner)  # type: ignore[arg-type]
    elif origin is tuple:
        item, *rest = get_args(inner)
        assert rest == [Ellipsis], "fixed-length tuples are not part of the camera model"
        out = list[_wire_type(item)]  # type: ignore[misc]
    elif origin in (Union, types.UnionType):
        members = get_args(inner)
        real = [m for m in members if m is not type(None)]
        mapped = Union[tuple(_wire_type(m) for m in real)]  # noqa: UP007
        if len(real) > 1 and all(_tag_of(m) for m in real):
            mapped = Annotated[mapped, Field(discriminator=TAG)]
        out = mapped | None if len(real) < len(members) else mapped
    else:
        out = inner
    return Annotated[out, *meta] if meta else out


def dump(obj: Any) -> Any:
    """The JSON form of a dataclass value (the stored and answered form)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: dump(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, list | tuple):
        return [dump(v) for v in obj]
    return obj


def _default(f: dataclasses.Field[Any], wire: Any) -> dict[str, Any]:
    """Field() keyword arguments for a dataclass field's default."""
    if not f.init:
        return {}  # a tag: required, so that the union can pick its member
    if f.default_factory is not dataclasses.MISSING:
        factory = f.default_factory
        return {"default_factory": lambda: _validate(wire, dump(factory()))}
    if f.default is dataclasses.MISSING:
        return {}
    if dataclasses.is_dataclass(f.default):
        value = f.default
        return {"default_factory": lambda: _validate(wire, dump(value))}
    return {"default": dump(f.default)}


def _validate(tp: Any, value: Any) -> Any:
    """A default in its pydantic form."""
    return TypeAdapter(tp).validate_python(value)


def fields_of(
    dc: type, exclude: tuple[str, ...] = (), overrides: dict[str, Any] | None = None
) -> dict[str, Any]:
    """create_model field definitions of a dataclass (`overrides`: other annotations)."""
    hints = get_type_hints(dc, include_extras=True)
    out: dict[str, Any] = {}
    for f in dataclasses.fields(dc):
        if f.name in exclude:
            continue
        tp = (overrides or {}).get(f.name, hints[f.name])
        wire = _wire_type(tp)
        docs = [m.documentation for m in _split(tp)[1] if isinstance(m, DocInfo)]
        desc = "; ".join(dict.fromkeys(docs)) or None
        out[f.name] = (wire, Field(description=desc, **_default(f, wire)))
    return out


_MODELS: dict[type, type[GeoModel]] = {}


def model_of(dc: type) -> type[GeoModel]:
    """The pydantic model of a geo dataclass (built once)."""
    if dc not in _MODELS:
        model = create_model(  # type: ignore[call-overload]
            dc.__name__, __base__=GeoModel, __doc__=dc.__doc__, __module__=__name__, **fields_of(dc)
        )
        model.__geo__ = dc
        _MODELS[dc] = model
    return _MODELS[dc]


def derive(
    dc: type,
    name: str,
    exclude: tuple[str, ...] = (),
    overrides: dict[str, Any] | None = None,
    base: type[BaseModel] = GeoModel,
) -> type[BaseModel]:
    """A variant of a dataclass's model (fields left out or typed otherwise); it does not
    build the dataclass."""
    return create_model(  # type: ignore[call-overload,no-any-return]
        name, __base__=base, __doc__=dc.__doc__, **fields_of(dc, exclude, overrides)
    )


# the stored intrinsics and the ones a client may send (a vendor's field-of-view table too)
STORED_INTRINSICS = _wire_type(LinearZoom | ZoomTable)
ANY_INTRINSICS = _wire_type(LinearZoom | ZoomTable | FovTable)
_TAGS = {_tag_of(dc) for dc in (LinearZoom, ZoomTable, FovTable)}


def _where(exc: ValidationError) -> tuple[list[str | int], str]:
    """The first error's location (without union tags) and message."""
    e = exc.errors()[0]
    loc = [p for p in e["loc"] if p not in _TAGS]
    return loc, e["msg"]


def _dotted(loc: list[str | int]) -> str:
    """['intrinsics', 'stops', 0, 'fx'] -> 'intrinsics.stops[0].fx'."""
    out = ""
    for p in loc:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out or "the version"


_loaded: weakref.WeakKeyDictionary[Any, tuple[dict[str, Any], Calibration]] = (
    weakref.WeakKeyDictionary()
)
_lock = threading.Lock()


def _wrap(deg: Any, half: float) -> Any:
    """An angle outside ±half brought into [-180, 180) (the same direction); others as is."""
    if isinstance(deg, int | float) and not isinstance(deg, bool) and not -half <= deg <= half:
        return (float(deg) + 180.0) % 360.0 - 180.0
    return deg


def canonical_mount(mount: Any) -> Any:
    """A stored or fitted mount with its angles in the model's ranges, the same rotation:
    roll wrapped into ±180, a negative lean turned into a positive one towards the opposite
    azimuth, azimuths wrapped (earlier versions stored fits unwrapped). The tilt offset is
    never wrapped: the elevation it gives must stay within ±90°."""
    if not isinstance(mount, dict):
        return mount
    m = dict(mount)
    if "roll_deg" in m:
        m["roll_deg"] = _wrap(m["roll_deg"], 180.0)
    lean = m.get("mount_tilt_deg")
    if isinstance(lean, int | float) and not isinstance(lean, bool) and lean < 0:
        m["mount_tilt_deg"] = -lean
        m["mount_tilt_azimuth_deg"] = _wrap(float(m.get("mount_tilt_azimuth_deg", 0.0)) + 180, 0)
    for k, half in (("azimuth_offset_deg", 720.0), ("mount_tilt_azimuth_deg", 360.0)):
        if k in m:
            m[k] = _wrap(m[k], half)
    return m


def load(row: Any) -> Calibration:
    """The camera model of a stored version (a row with a column per Calibration field);
    409 naming the camera, the version and the field when it no longer parses. Remembered
    per row object while its columns stay equal (a cached row is parsed once)."""
    data = {f.name: getattr(row, f.name) for f in dataclasses.fields(Calibration)}
    with _lock:
        hit = _loaded.get(row)
    if hit is not None and hit[0] == data:
        return hit[1]
    try:
        stored = {**data, "mount": canonical_mount(data["mount"])}
        cal: Calibration = model_of(Calibration).model_validate(stored).geo
    except ValidationError as exc:
        loc, msg = _where(exc)
        raise ConflictError(
            f"camera {row.camera_id}: calibration version {row.version} cannot be read "
            f"({_dotted(loc)}: {msg}); add a new version or activate another"
        ) from exc
    with _lock:
        _loaded[row] = (copy.deepcopy(data), cal)
    return cal


def columns(cal: Calibration) -> dict[str, Any]:
    """The stored form of a version: a column per Calibration field."""
    return {f.name: dump(getattr(cal, f.name)) for f in dataclasses.fields(Calibration)}


def defaults(dc: type) -> dict[str, Any]:
    """The JSON form of a dataclass's defaults (fields without one are left out)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(dc):
        if f.default_factory is not dataclasses.MISSING:
            out[f.name] = dump(f.default_factory())
        elif f.init and f.default is not dataclasses.MISSING:
            out[f.name] = dump(f.default)
    return out


def new_version(data: dict[str, Any], width: int, height: int) -> Calibration:
    """A version about to be stored, from its JSON form (a field-of-view table becomes a zoom
    table for a width x height picture); 422 naming the field when it does not validate."""
    intr = data.get("intrinsics")
    fov = isinstance(intr, dict) and intr.get(TAG) == _tag_of(FovTable)
    if fov:
        table = parse(FovTable, intr, ("body", "intrinsics")).zoom_table(width, height)
        data = {**data, "intrinsics": dump(table)}
    known = {f.name for f in dataclasses.fields(Calibration)}
    try:
        return parse(Calibration, {k: v for k, v in data.items() if k in known})  # type: ignore[no-any-return]
    except InvalidError as exc:
        if not (fov and exc.loc[:3] == ["body", "intrinsics", "stops"] and len(exc.loc) > 3):
            raise
        i = exc.loc[3]
        raise InvalidError(
            f"the field of view of entry {i} gives a zoom stop outside the model ({exc.message})",
            ["body", "intrinsics", _tag_of(FovTable), "entries", i],  # type: ignore[list-item]
        ) from exc


def parse(dc: type, data: Any, where: tuple[str | int, ...] = ("body",)) -> Any:
    """A dataclass from its JSON form; 422 naming the field (under `where`) when invalid."""
    try:
        return model_of(dc).model_validate(data).geo
    except ValidationError as exc:
        loc, msg = _where(exc)
        raise InvalidError(f"{_dotted(loc)}: {msg}", [*where, *loc]) from exc


def intrinsics(data: dict[str, Any], width: int, height: int) -> Intrinsics:
    """Intrinsics from their JSON form (a field-of-view table for a width x height picture)."""
    tag = data.get(TAG)
    dc = {_tag_of(c): c for c in (LinearZoom, ZoomTable, FovTable)}.get(tag)  # type: ignore[arg-type]
    if dc is None:
        raise InvalidError(f"unknown intrinsics model {tag!r}", ["body", "intrinsics", TAG])
    got = parse(dc, data, ("body", "intrinsics"))
    return got.zoom_table(width, height) if isinstance(got, FovTable) else got  # type: ignore[no-any-return]
