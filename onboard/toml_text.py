"""TOML files as UTF-8 text: a file that is not UTF-8 gives an error naming the key (or line) of the bad byte.

TOML 1.0 (§"Spec": "A TOML file must be a valid UTF-8 encoded Unicode document") admits no other encoding.
Python's ``tomllib`` raises a bare ``UnicodeDecodeError`` on such a file; :func:`decode_toml` turns it into
:class:`NotUtf8Error` with the key whose value (or name) holds the first bad byte and its line and column, so the
scenario and mission loaders can report ``file: key: not UTF-8 …`` like any other bad value.
"""

from __future__ import annotations

import tomllib
from typing import Any

__all__ = ["NotUtf8Error", "decode_toml"]


class NotUtf8Error(ValueError):
    """The file is not UTF-8: ``key`` holds the bad byte ("" when it is in a comment or outside any value)."""

    def __init__(self, key: str, reason: str):
        self.key, self.reason = key, reason
        super().__init__(f"{key or '(top level)'}: {reason}")


def decode_toml(data: bytes) -> str:
    """The UTF-8 text of a TOML file's bytes; raises :class:`NotUtf8Error` (line, column, key) otherwise."""
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        start = exc.start
    line = data.count(b"\n", 0, start) + 1
    column = start - (data.rfind(b"\n", 0, start) + 1) + 1
    key = _key_with_bad_byte(data)
    where = f"line {line}, column {column}"
    raise NotUtf8Error(key, f"not UTF-8 text (TOML files must be UTF-8): byte 0x{data[start]:02x} at {where}")


def _key_with_bad_byte(data: bytes) -> str:
    """The dotted key of the first value or key name holding an undecodable byte, or ""."""
    try:
        parsed = tomllib.loads(data.decode("utf-8", "surrogateescape"))
    except (tomllib.TOMLDecodeError, ValueError):
        return ""
    return _find(parsed, "") or ""


def _bad(s: str) -> bool:
    return any("\udc80" <= ch <= "\udcff" for ch in s)


def _find(value: Any, path: str) -> str | None:
    if isinstance(value, dict):
        for k, v in value.items():
            sub = f"{path}.{k}" if path else str(k)
            if _bad(str(k)):
                return sub.encode("utf-8", "replace").decode("utf-8")
            found = _find(v, sub)
            if found is not None:
                return found
    elif isinstance(value, list):
        for i, v in enumerate(value):
            found = _find(v, f"{path}[{i}]")
            if found is not None:
                return found
    elif isinstance(value, str) and _bad(value):
        return path
    return None
