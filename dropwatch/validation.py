"""Turning bad YAML and pydantic errors into the one line a user reads: the key path, the value
given, the problem and the valid choices. Shared by the config, dataset and calibration loaders,
with :class:`StrictModel`, the base of every settings model: finite numbers, and true/false
never taken for a number."""

from __future__ import annotations

import enum
import typing
from pathlib import Path

from pydantic import BaseModel, ValidationError, field_validator

from dropwatch import safe_yaml


def load_yaml_mapping(path: Path, error: type[Exception], what: str, text: str | None = None
                      ) -> dict:
    """The YAML mapping in ``path`` (or ``text``), read by :mod:`dropwatch.safe_yaml` (UTF-8,
    bounded size, aliases and depth); anything else raises ``error`` naming the file, the line
    or byte of the problem, and ``what`` the top level should hold."""
    try:
        data = safe_yaml.parse(safe_yaml.read_text(Path(path)) if text is None else text)
    except OSError as exc:
        raise error(f"{path}: cannot read: {exc.strerror or exc}") from None
    except safe_yaml.YamlFileError as exc:
        raise error(f"{path}: {exc}") from None
    if not isinstance(data, dict):
        raise error(f"{path}: the top level must be a mapping of {what}, got "
                    f"{type(data).__name__}")
    return data


def _takes_bool(ann) -> bool:
    """Whether a field annotated ``ann`` may hold a bool (a nested model decides for itself)."""
    if ann is bool or ann is typing.Any or ann is object:
        return True
    if isinstance(ann, type) and issubclass(ann, BaseModel):
        return True
    if typing.get_origin(ann) is typing.Literal:
        return any(isinstance(a, bool) for a in typing.get_args(ann))
    return any(_takes_bool(a) for a in typing.get_args(ann))


def _holds_bool(value) -> bool:
    if isinstance(value, bool):
        return True
    if isinstance(value, (list, tuple)):
        return any(_holds_bool(v) for v in value)
    if isinstance(value, dict):
        return any(_holds_bool(v) for v in value.values())
    return False


class StrictModel(BaseModel):
    """A settings model: unknown keys are errors, numbers must be finite (a field that may be
    infinite says so with its own ``allow_inf_nan``), and YAML's true/false is refused where a
    number is wanted (pydantic would take it for 1/0)."""

    model_config = {"extra": "forbid", "frozen": True, "allow_inf_nan": False}

    @field_validator("*", mode="before")
    @classmethod
    def _no_bool_for_a_number(cls, value, info):
        field = cls.model_fields.get(info.field_name)
        if field is not None and not _takes_bool(field.annotation) and _holds_bool(value):
            raise ValueError("true/false is not a number; give a number")
        return value


def _key_path(prefix: str, loc: tuple) -> str:
    parts = [prefix] if prefix else []
    for item in loc:
        parts.append(f"[{item}]" if isinstance(item, int) else str(item))
    return ".".join(parts).replace(".[", "[") or "(top level)"


def _model_at(model: type[BaseModel], loc: tuple) -> type[BaseModel] | None:
    """The (nested) model whose field ``loc`` ends in, for listing its valid fields."""
    for item in loc:
        field = model.model_fields.get(item) if isinstance(item, str) else None
        ann = field.annotation if field else None
        candidates = [ann, *typing.get_args(ann)]
        nested = [c for c in candidates if isinstance(c, type) and issubclass(c, BaseModel)]
        if not nested:
            return None
        model = nested[0]
    return model


def _choices(model: type[BaseModel], loc: tuple) -> list[str]:
    owner = _model_at(model, loc[:-1])
    field = owner.model_fields.get(loc[-1]) if owner and isinstance(loc[-1], str) else None
    for ann in [field.annotation, *typing.get_args(field.annotation)] if field else []:
        if isinstance(ann, type) and issubclass(ann, enum.Enum):
            return [m.value for m in ann]
    return []


_BOUNDS = (("gt", "> {}"), ("ge", ">= {}"), ("lt", "< {}"), ("le", "<= {}"))


def _bounds(metadata) -> list[str]:
    # pydantic keeps Field(gt=…) as annotated_types' Gt(gt=…) and kin
    return [text.format(getattr(m, attr)) for m in metadata for attr, text in _BOUNDS
            if getattr(m, attr, None) is not None]


def _element_bounds(ann) -> list[str]:
    """The bounds an element type of ``ann`` carries (``tuple[Annotated[float, Field(ge=0)],
    …]``), the first found."""
    if typing.get_origin(ann) is typing.Annotated:
        base, *extra = typing.get_args(ann)
        return (_bounds(extra) or _bounds([m for e in extra for m in getattr(e, "metadata", [])])
                or _element_bounds(base))
    for arg in typing.get_args(ann):
        found = _element_bounds(arg)
        if found:
            return found
    return []


def _valid_range(model: type[BaseModel], loc: tuple) -> str:
    """The bounds on the field ``loc`` is in (``> 0, <= 1``), or "" when it has none."""
    for end in range(len(loc), 0, -1):
        owner = _model_at(model, loc[:end - 1])
        field = owner.model_fields.get(loc[end - 1]) if owner and \
            isinstance(loc[end - 1], str) else None
        if field is not None:
            within = end < len(loc)  # an element of the field: its element type's bounds
            return ", ".join(_bounds(field.metadata) or
                             (_element_bounds(field.annotation) if within else []))
    return ""


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 80 else f"{text[:77]}..."


def describe_validation_error(exc: ValidationError, model: type[BaseModel], *, prefix: str = "",
                              item: str = "setting") -> str:
    """The first error of ``exc`` as ``key.path: problem`` (without the file name)."""
    err = exc.errors()[0]
    loc = tuple(err["loc"])
    key = _key_path(prefix, loc)
    value = err.get("input")
    if err["type"] == "extra_forbidden":
        what = "section" if item == "setting" and not prefix and len(loc) == 1 else item
        owner = _model_at(model, loc[:-1])
        valid = ", ".join(sorted(owner.model_fields)) if owner else "(none)"
        return f"{key}: unknown {what} (value {_short(value)}); valid {what}s: {valid}"
    if err["type"] == "missing":
        return f"{key}: missing; it is required"
    if err["type"] == "enum":
        return (f"{key}: {value!r} is not a valid choice; valid choices: "
                f"{', '.join(_choices(model, loc))}")
    if err["type"] == "finite_number":
        bounds = _valid_range(model, loc)
        return (f"{key}: {value!r} is invalid: must be a finite number"
                + (f" {bounds}" if bounds else ""))
    return f"{key}: {_short(value)} is invalid: {err['msg']}"


def check_views(views: dict[str, tuple[int, int, int, int]], *, allow_single: bool = False
                ) -> dict:
    """Raise ValueError unless ``views`` holds ``real`` and ``mirror`` (or, with
    ``allow_single``, one view of any name), each rectangle with x, y >= 0 and w, h > 0."""
    if set(views) != {"real", "mirror"} and not (allow_single and len(views) == 1):
        needs = "the views 'real' and 'mirror', or a single view" if allow_single else \
            "exactly the views 'real' and 'mirror'"
        raise ValueError(f"needs {needs}; got {sorted(views)}")
    for name, (x, y, w, h) in views.items():
        if w <= 0 or h <= 0 or x < 0 or y < 0:
            raise ValueError(f"view {name!r} rectangle {[x, y, w, h]} must have x, y >= 0 "
                             "and w, h > 0")
    return views
