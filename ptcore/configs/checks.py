"""Checking an ``options`` table against declared fields: unknown keys and ill-typed values are a
one-line ValueError naming the option as the command line spells it (``--map.lengthscale``)."""

from __future__ import annotations

import dataclasses
import inspect
from dataclasses import MISSING

import numpy as np

__all__ = ["declared_fields", "check_options", "known_keys", "option_schema"]


def declared_fields(cls) -> dict[str, tuple[str, object]]:
    """name -> (annotation text, default) of a dataclass's fields (its declared options); {} for a
    class that declares none."""
    if not dataclasses.is_dataclass(cls):
        return {}
    out = {}
    for f in dataclasses.fields(cls):
        if f.default is not MISSING:
            default = f.default
        elif f.default_factory is not MISSING:
            default = f.default_factory()
        else:
            default = None
        out[f.name] = (f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type)), default)
    return out


def _type_error(value, ann: str, default) -> str | None:
    """Why ``value`` does not fit a field of annotation ``ann`` and default ``default``, or None."""
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if value is None and ("None" in ann or default is None):
        return None
    if isinstance(default, bool) or ann == "bool":
        return None if isinstance(value, bool) else f"expected true or false, got {value!r}"
    if isinstance(value, (list, tuple)) and ("list" in ann or "tuple" in ann):
        flat = list(np.ravel(np.array(value, dtype=object)))
        numeric = ("float" in ann or "int" in ann) and "str" not in ann
        ok = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in flat) if numeric else True
        return None if ok else f"expected a list of numbers, got {value!r}"
    if isinstance(default, (int, float)) or ann.startswith(("float", "int")):
        if "str" in ann and isinstance(value, str):
            return None
        if "dict" in ann and isinstance(value, dict):
            return None
        if not number:
            return f"expected a number, got {value!r}"
        if isinstance(default, int) and not isinstance(default, bool) and "float" not in ann:
            if not float(value).is_integer():
                return f"expected an integer, got {value!r}"
        return None
    if isinstance(default, str) and ann in ("str", "") and not isinstance(value, str):
        return f"expected a string, got {value!r}"
    if ann.startswith("dict") and not isinstance(value, dict):
        return f"expected a table, got {value!r}"
    return None


def _as_fields(schema) -> dict[str, tuple[str, object]]:
    if isinstance(schema, dict) and all(isinstance(v, tuple) for v in schema.values()):
        return schema  # declared_fields' own form
    if isinstance(schema, dict):  # the older form: name -> inspect.Parameter
        return {
            n: (
                str(p.annotation) if p.annotation is not inspect.Parameter.empty else "",
                None if p.default is inspect.Parameter.empty else p.default,
            )
            for n, p in schema.items()
        }
    return declared_fields(schema)


def check_options(section: str, options: dict, schema, flag: str) -> dict:
    """``options`` if every key is a declared field of ``schema`` (a dataclass) with a value of its
    type; else a one-line ValueError: ``--map.lenghtscale: unknown map option (known: ...)``."""
    if not isinstance(options, dict):
        raise ValueError(f"{flag.rstrip('.')}: expected a table of options, got {options!r}")
    fields = _as_fields(schema)
    for key, value in options.items():
        name = f"{flag}{key}" if flag.endswith(".") else f"{flag} {key}"
        if key not in fields:
            raise ValueError(f"{name}: unknown {section} option (known: {', '.join(sorted(fields)) or 'none'})")
        why = _type_error(value, *fields[key])
        if why:
            raise ValueError(f"{name}: {why}")
    return dict(options)


def known_keys(cls, data: dict, where: str, also=()) -> dict:
    """``data`` if its keys are fields of the dataclass ``cls`` (or in ``also``); else a one-line ValueError."""
    names = [f.name for f in dataclasses.fields(cls)] + list(also)
    unknown = set(data) - set(names)
    if unknown:
        raise ValueError(f"{where}: unknown keys {sorted(unknown)} (known: {', '.join(names)})")
    return data


def option_schema(target, exclude=()) -> dict[str, inspect.Parameter]:
    """Keyword parameters of a callable, a class (its ``__init__``) or a dataclass, by name.

    Kept for callers of the earlier API; the config sections check their options against the
    declared fields of :mod:`ptcore.configs.options`, and the tests compare those with this."""
    if dataclasses.is_dataclass(target):
        return {
            n: inspect.Parameter(n, inspect.Parameter.KEYWORD_ONLY, annotation=a, default=d)
            for n, (a, d) in declared_fields(target).items()
            if n not in exclude
        }
    fn = target.__init__ if inspect.isclass(target) else target
    own = {
        n: p
        for n, p in inspect.signature(fn).parameters.items()
        if n != "self" and n not in exclude and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
    }
    for other in getattr(target, "passes_options_to", ()):
        own = {**option_schema(other, exclude), **own}
    return own
