"""TOML configuration files -> parameter pytrees, with validation that names the bad field.

Every loader reads one table of a TOML file against a *schema*: a mapping from field name to a
:class:`Field` that says whether the value must be positive or merely non-negative. A missing
field, an unknown field, a non-numeric value or a value out of range raises :class:`ConfigError`
whose message names the file, the table, the field and the offending value.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

__all__ = ["ConfigError", "Field", "CONFIG_DIR", "read_toml", "validate_table", "validate_switches",
           "config_path", "read_gravity_and_table", "is_concrete", "shipped_configs"]

#: The parameter sets shipped with jaxbal: package data ``jaxbal/configs/*.toml``, found through
#: :mod:`importlib.resources` so that they resolve in a checkout and in an installed wheel alike.
CONFIG_DIR = Path(str(resources.files("jaxbal").joinpath("configs")))


def shipped_configs() -> list[str]:
    """Names (without ``.toml``) of the parameter sets shipped with jaxbal."""
    root = resources.files("jaxbal").joinpath("configs")
    return sorted(t.name[:-5] for t in root.iterdir() if t.name.endswith(".toml"))


class ConfigError(ValueError):
    """A configuration file is missing, malformed, or has a bad field."""


@dataclass(frozen=True)
class Field:
    """Validation rule of one numeric field.

    Attributes:
        sign: ``"positive"`` (> 0), ``"nonnegative"`` (>= 0) or ``"any"`` (finite real).
        doc: what the field means, with its unit.
    """

    sign: str = "positive"
    doc: str = ""


def config_path(name: str | Path) -> Path:
    """Resolve ``name``: a path that exists (relative to the working folder) wins; otherwise the
    name of a parameter set shipped with jaxbal (``"balancer2d"`` or ``"balancer2d.toml"``)."""
    p = Path(name)
    if p.exists():
        return p
    root = resources.files("jaxbal").joinpath("configs")
    if len(p.parts) == 1:
        for cand in (p.name, f"{p.name}.toml"):
            t = root.joinpath(cand)
            if t.is_file():
                return Path(str(t))
    raise ConfigError(f"{name}: no such configuration file (not a path from {Path.cwd()}, and "
                      f"not a shipped parameter set: {', '.join(shipped_configs())})")


def read_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file, turning parse errors into :class:`ConfigError` naming the file."""
    p = config_path(path)
    try:
        with open(p, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: not UTF-8 text (byte {exc.start}: {exc.reason})") from None
    except IsADirectoryError:
        raise ConfigError(f"{p}: is a folder, not a configuration file") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read: {exc.strerror or exc}") from None


def _check_number(where: str, name: str, value: Any, rule: Field) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where}: field '{name}' must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ConfigError(f"{where}: field '{name}' must be finite, got {value!r}")
    if rule.sign == "positive" and not v > 0:
        raise ConfigError(f"{where}: field '{name}' must be positive, got {value!r}")
    if rule.sign == "nonnegative" and not v >= 0:
        raise ConfigError(f"{where}: field '{name}' must be non-negative, got {value!r}")
    return v


def validate_table(
    table: Mapping[str, Any] | None,
    schema: Mapping[str, Field],
    where: str,
    optional: Mapping[str, float] | None = None,
) -> dict[str, float]:
    """Check one table against ``schema`` and return its values as floats.

    Args:
        table: the parsed TOML table (``None`` if the table is absent).
        schema: required fields and their rules.
        where: a description used in messages, e.g. ``"jaxbal/configs/balancer2d.toml [simulator]"``.
        optional: fields that may be omitted, with their defaults (validated by ``schema`` too).
    """
    if table is None:
        raise ConfigError(f"{where}: table is missing")
    if not isinstance(table, Mapping):
        raise ConfigError(f"{where}: expected a table, got {table!r}")
    optional = dict(optional or {})
    unknown = sorted(set(table) - set(schema))
    if unknown:
        raise ConfigError(
            f"{where}: unknown field '{unknown[0]}' = {table[unknown[0]]!r} "
            f"(known fields: {', '.join(schema)})"
        )
    out: dict[str, float] = {}
    for name, rule in schema.items():
        if name not in table:
            if name in optional:
                out[name] = float(optional[name])
                continue
            raise ConfigError(f"{where}: required field '{name}' is missing ({rule.doc})")
        out[name] = _check_number(where, name, table[name], rule)
    return out


def validate_switches(table: Mapping[str, Any] | None, known: tuple[str, ...],
                      where: str) -> dict[str, bool]:
    """Check a table of on/off switches (each ``true``/``false``, names from ``known``) and
    return the switches it sets (absent means the caller's default)."""
    if table is not None and not isinstance(table, Mapping):
        raise ConfigError(f"{where}: expected a table, got {table!r}")
    table = dict(table or {})
    bad = sorted(set(table) - set(known))
    if bad:
        raise ConfigError(f"{where}: unknown field '{bad[0]}' (known: {known})")
    for k, val in table.items():
        if not isinstance(val, bool):
            raise ConfigError(f"{where}: field '{k}' must be true/false, got {val!r}")
    return table


def read_gravity_and_table(data: Mapping[str, Any], where: str, table: str) -> tuple[float, Any]:
    """The top-level ``g`` (default 9.81, positive) and table ``[table]`` of a parameter file.

    Any other top-level scalar is an unknown field; a missing table lists the tables present.
    """
    top = {k: v for k, v in data.items() if not isinstance(v, dict)}
    unknown = sorted(set(top) - {"g"})
    if unknown:
        raise ConfigError(f"{where}: unknown field '{unknown[0]}' = {top[unknown[0]]!r}")
    g = validate_table({"g": top.get("g", 9.81)}, {"g": Field("positive", "gravity, m/s^2")},
                       where)["g"]
    if table not in data or not isinstance(data[table], dict):
        tables = [k for k, v in data.items() if isinstance(v, dict)]
        raise ConfigError(f"{where}: no table [{table}] (tables present: {', '.join(tables)})")
    return g, data[table]


def is_concrete(*xs) -> bool:
    """``True`` if no leaf of ``xs`` is a JAX tracer (so Python-side validation can run)."""
    import jax

    return not any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(xs))
