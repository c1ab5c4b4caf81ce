"""Strict reading of TOML tables: unknown keys, missing keys and wrong types are errors.

Every config file of the project (vehicle file, pipeline config, signal maps) goes
through :func:`take`, so a typo in a key is reported with its dotted path instead of
being silently ignored.
"""
from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any, Mapping

from onboard.errors import ConfigError

_MISSING = object()


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file; an unreadable or malformed file raises :class:`ConfigError`."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{p}: file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read: {exc}") from None


class Table:
    """A view of one TOML table that tracks which keys were read.

    Call :meth:`finish` after reading: any key not read is an unknown key.
    """

    def __init__(self, data: Mapping[str, Any], where: str, source: str = "") -> None:
        if not isinstance(data, Mapping):
            raise ConfigError(f"{source}{where}: expected a table, got {type(data).__name__}")
        self._data = data
        self._where = where
        self._source = source
        self._seen: set[str] = set()

    def _key(self, key: str) -> str:
        return f"{self._source}{self._where + '.' if self._where else ''}{key}"

    def has(self, key: str) -> bool:
        return key in self._data

    def get(self, key: str, kind: type | tuple[type, ...], default: Any = _MISSING) -> Any:
        """Return ``data[key]`` checked against ``kind``; missing without default is an error."""
        self._seen.add(key)
        if key not in self._data:
            if default is _MISSING:
                raise ConfigError(f"{self._key(key)}: missing key")
            return default
        value = self._data[key]
        kinds = kind if isinstance(kind, tuple) else (kind,)
        if float in kinds and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if isinstance(value, bool) and bool not in kinds:
            raise ConfigError(f"{self._key(key)}: expected {_names(kinds)}, got bool")
        if not isinstance(value, kinds):
            raise ConfigError(f"{self._key(key)}: expected {_names(kinds)}, got {type(value).__name__}")
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"{self._key(key)}: must be finite, got {value}")
        return value

    def positive(self, key: str, default: Any = _MISSING) -> float:
        value = self.get(key, float, default)
        if value is not None and not value > 0:
            raise ConfigError(f"{self._key(key)}: must be > 0, got {value}")
        return value

    def non_negative(self, key: str, default: Any = _MISSING) -> float:
        value = self.get(key, float, default)
        if value is not None and value < 0:
            raise ConfigError(f"{self._key(key)}: must be >= 0, got {value}")
        return value

    def float_list(self, key: str, default: Any = _MISSING, positive: bool = False) -> list[float]:
        value = self.get(key, list, default)
        out: list[float] = []
        for i, v in enumerate(value):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"{self._key(key)}[{i}]: expected a finite number, got {v!r}")
            if positive and not v > 0:
                raise ConfigError(f"{self._key(key)}[{i}]: must be > 0, got {v}")
            out.append(float(v))
        return out

    def table(self, key: str, default: Any = _MISSING) -> "Table":
        self._seen.add(key)
        if key not in self._data:
            if default is _MISSING:
                raise ConfigError(f"{self._key(key)}: missing table")
            return Table(default, self._where + "." + key if self._where else key, self._source)
        return Table(self._data[key], self._where + "." + key if self._where else key, self._source)

    def error(self, key: str, message: str) -> ConfigError:
        return ConfigError(f"{self._key(key)}: {message}")

    def finish(self) -> None:
        unknown = sorted(set(self._data) - self._seen)
        if unknown:
            raise ConfigError(f"{self._key(unknown[0])}: unknown key" + (
                f" (also: {', '.join(unknown[1:])})" if len(unknown) > 1 else ""))


def _names(kinds: tuple[type, ...]) -> str:
    return " or ".join(k.__name__ for k in kinds)
