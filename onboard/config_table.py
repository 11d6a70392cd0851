"""The typed readers of the mission's TOML tables (``onboard.mission_config``, ``onboard.baseline_config``): each
names the full key (``source: key``) and why in its :class:`MissionConfigError`, and a table refuses keys it did
not read (:meth:`_Table.finish`)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["MissionConfigError"]


class MissionConfigError(ValueError):
    """A mission key is missing, of the wrong type or out of range; the message names the key and why."""


# ---------------------------------------------------------------------------------------------------------------
# small typed readers: each names the full key (``source: key``) in its error
class _Table:
    def __init__(self, data: Any, path: str, source: str):
        if not isinstance(data, dict):
            raise MissionConfigError(f"{source}: {path or 'mission'}: expected a table, got {type(data).__name__}")
        self.data = dict(data)
        self.path = path
        self.source = source
        self.used: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def error(self, name: str, why: str) -> MissionConfigError:
        return MissionConfigError(f"{self.source}: {self.key(name)}: {why}")

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: Any = ...) -> Any:
        self.used.add(name)
        if name not in self.data:
            if default is ...:
                raise self.error(name, "required key is missing")
            return default
        return self.data[name]

    def number(self, name: str, default: Any = ..., *, lo=None, hi=None, lo_open=False, why="") -> float:
        v = self.raw(name, default)
        if v is None:
            return None
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise self.error(name, f"expected a number, got {v!r}")
        v = float(v)
        if not math.isfinite(v):
            raise self.error(name, f"must be finite, got {v!r}")
        if lo is not None and (v < lo or (lo_open and v == lo)):
            raise self.error(name, f"must be {'>' if lo_open else '>='} {lo:g}{why}, got {v:g}")
        if hi is not None and v > hi:
            raise self.error(name, f"must be <= {hi:g}{why}, got {v:g}")
        return v

    def integer(self, name: str, default: Any = ..., *, lo=None, hi=None, why="") -> int:
        v = self.raw(name, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error(name, f"expected an integer, got {v!r}")
        if lo is not None and v < lo:
            raise self.error(name, f"must be >= {lo}{why}, got {v}")
        if hi is not None and v > hi:
            raise self.error(name, f"must be <= {hi}{why}, got {v}")
        return v

    def string(self, name: str, default: Any = ..., *, choices=None) -> str:
        v = self.raw(name, default)
        if not isinstance(v, str):
            raise self.error(name, f"expected a string, got {v!r}")
        if choices is not None and v not in choices:
            raise self.error(name, f"must be one of {', '.join(map(repr, choices))}, got {v!r}")
        return v

    def boolean(self, name: str, default: Any = ...) -> bool:
        v = self.raw(name, default)
        if not isinstance(v, bool):
            raise self.error(name, f"expected true or false, got {v!r}")
        return v

    def table(self, name: str, required: bool = False) -> _Table:
        v = self.raw(name, ... if required else {})
        return _Table(v, self.key(name), self.source)

    def finish(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            raise self.error(unknown[0], "unknown key" + (f" (also: {', '.join(unknown[1:])})" if unknown[1:] else ""))


def _pair(t: _Table, name: str, default: Any = ..., what: str = "[a, b]") -> tuple[float, float] | None:
    v = t.raw(name, default)
    if v is None:
        return None
    if (
        not isinstance(v, list | tuple)
        or len(v) != 2
        or not all(isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in v)
    ):
        raise t.error(name, f"expected {what} (two numbers), got {v!r}")
    return float(v[0]), float(v[1])


def _vectors(t: _Table, name: str, default, why: str) -> tuple:
    v = t.raw(name, default)
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise t.error(name, f"expected two [x, y, z] arrays{why}, got {v!r}") from None
    if a.shape != (2, 3) or not np.all(np.isfinite(a)):
        raise t.error(name, f"expected two [x, y, z] arrays{why}, got {v!r}")
    return tuple(map(tuple, a.tolist()))
