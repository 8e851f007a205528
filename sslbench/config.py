"""Typed, validated configuration shared by every stage.

All config models forbid unknown keys; :func:`validate` turns pydantic's error into one line
that names the bad key and, for a misspelling, the nearest valid key.
"""

from __future__ import annotations

import difflib
from pathlib import Path
from typing import Any, ClassVar, TypeVar, get_args

from pydantic import BaseModel, ConfigDict, ValidationError, model_serializer

from sslbench.errors import UserError

M = TypeVar("M", bound=BaseModel)


class StrictModel(BaseModel):
    """Base for every config: unknown keys are errors, values are validated on assignment.

    ``dump_omits`` names fields that a dump leaves out while they hold the value given: a field added
    later keeps the dumps (and the run ids and fingerprints hashed from them) of configs made before it.
    """

    model_config = ConfigDict(extra="forbid", validate_assignment=True)
    dump_omits: ClassVar[dict[str, Any]] = {}

    @model_serializer(mode="wrap")
    def _dump_without_omitted(self, handler):
        data = handler(self)
        if isinstance(data, dict):
            for name, value in self.dump_omits.items():
                if name in data and getattr(self, name) == value:
                    del data[name]
        return data


def _model_in(ann: Any) -> type[BaseModel] | None:
    """The first model in an annotation, looking inside Optional[...], list[...], tuple[...] and the like."""
    queue = [ann]
    while queue:
        a = queue.pop(0)
        if isinstance(a, type) and issubclass(a, BaseModel):
            return a
        queue.extend(get_args(a))
    return None


def _fields_at(model: type[BaseModel], loc: tuple) -> list[str]:
    """The valid field names of the (nested, list-indexed) model that ``loc`` points into."""
    current: Any = model
    for part in loc[:-1]:
        if isinstance(part, int) and current is not None:
            continue  # an item of a list/tuple of models: the same model
        if isinstance(current, type) and issubclass(current, BaseModel) and part in current.model_fields:
            current = _model_in(current.model_fields[part].annotation)
        else:
            current = None
        if current is None:
            return []
    if isinstance(current, type) and issubclass(current, BaseModel):
        return list(current.model_fields)
    return []


def describe_error(model: type[BaseModel], exc: ValidationError, where: str = "config") -> str:
    """One line naming the first problem of a pydantic validation error."""
    err = exc.errors()[0]
    loc = tuple(err.get("loc", ()))
    key = ".".join(str(p) for p in loc) or "(root)"
    if err.get("type") == "extra_forbidden":
        valid = _fields_at(model, loc)
        near = difflib.get_close_matches(str(loc[-1]), valid, n=1, cutoff=0.5)
        hint = f"; did you mean {'.'.join([*map(str, loc[:-1]), near[0]])!r}?" if near else (
            f"; valid keys: {', '.join(valid)}" if valid else "")
        return f"{where}: unknown key {key!r}{hint}"
    return f"{where}: {key}: {err.get('msg', 'invalid value')}"


def validate(model: type[M], data: Any, where: str = "config") -> M:
    """Validate ``data`` against ``model``; raise :class:`UserError` with one clear line on failure."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise UserError(describe_error(model, exc, where)) from None


def read_yaml_mapping(path: str | Path, what: str, expected: str) -> dict:
    """The mapping in YAML file ``path``; a missing file, bad YAML (with its line) or a non-mapping is a
    one-line :class:`UserError` that starts with ``what`` (e.g. "recipe"); ``expected`` describes the mapping."""
    import yaml

    path = Path(path)
    if path.is_dir():
        raise UserError(f"{what} {str(path)!r} is a directory; give the YAML file")
    if not path.is_file():
        raise UserError(f"{what} {str(path)!r} not found")
    try:
        data = yaml.safe_load(path.read_text())
    except UnicodeDecodeError:
        raise UserError(f"{what} {path}: not a text file (not UTF-8)") from None
    except OSError as exc:
        raise UserError(f"{what} {path}: cannot be read ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        line = getattr(getattr(exc, "problem_mark", None), "line", None)
        raise UserError(f"{what} {path}: not valid YAML" + (f" (line {line + 1})" if line is not None else "")) from None
    if not isinstance(data, dict):
        raise UserError(f"{what} {path}: expected {expected}")
    return data
