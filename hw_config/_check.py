"""Small typed readers over parsed YAML that record issues instead of raising.

Each reader returns the checked value, or None after recording why it is
unusable, so one pass over a file finds every problem. Numbers must be
finite and inside a physical bound: ``1e308 kg`` is a typo, not a robot.
"""

from __future__ import annotations

import difflib
import math
import re
from typing import Any, Iterable

from hw_config.issues import ConfigIssue

__all__ = ["Checker", "NAME_RE", "join"]

NAME_RE = re.compile(r"[a-z][a-z0-9_-]*")
_MAX_NAME = 64


def join(base: str, key: str | int) -> str:
    """Key path of ``key`` under ``base``: ``a.b`` for names, ``a[2]`` for list indices."""
    if isinstance(key, int):
        return f"{base}[{key}]"
    return f"{base}.{key}" if base else key


def describe(value: Any) -> str:
    """How a wrong value is shown in a message: its YAML kind and a short repr."""
    if isinstance(value, bool):
        return f"a boolean ({str(value).lower()})"
    if value is None:
        return "nothing (null)"
    if isinstance(value, (int, float)):
        return f"the number {value!r}"
    if isinstance(value, str):
        text = value if len(value) <= 40 else value[:37] + "..."
        return f"the string {text!r}"
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, list):
        return "a list"
    return f"a {type(value).__name__} value"


def _fmt(x: float) -> str:
    return f"{x:g}"


class Checker:
    """Collects :class:`ConfigIssue` for one file while its values are read."""

    def __init__(self, file: str, lines: dict[str, int] | None = None) -> None:
        self.file = file
        self.lines = lines or {}
        self.issues: list[ConfigIssue] = []
        self._seen: set[ConfigIssue] = set()  # O(1) de-duplication: a file may hold thousands of issues

    def issue(self, path: str, reason: str) -> None:
        """Record a problem at ``path`` (the source line is appended when known)."""
        line = self.lines.get(path)
        found = ConfigIssue(self.file, path or "(top)", reason + (f" (line {line})" if line else ""))
        if found not in self._seen:  # a shared default checked once per user is reported once
            self._seen.add(found)
            self.issues.append(found)

    def mapping(self, value: Any, path: str, required: Iterable[str], optional: Iterable[str] = ()) -> dict[str, Any] | None:
        """Check ``value`` is a mapping with exactly the allowed keys; report missing and unknown ones."""
        if not isinstance(value, dict):
            self.issue(path, f"expected a mapping, got {describe(value)}")
            return None
        req, opt = list(required), list(optional)
        allowed = req + opt
        missing = [k for k in req if k not in value]
        explained: set[str] = set()
        for key in value:
            if not isinstance(key, str):
                self.issue(path, f"keys must be names, got {describe(key)}")
            elif key not in allowed:
                close = difflib.get_close_matches(key, allowed, n=1, cutoff=0.6)
                if close and close[0] in missing and close[0] not in explained:
                    explained.add(close[0])
                    hint = f"; did you mean '{close[0]}' (which is missing)?"
                else:
                    hint = f"; did you mean '{close[0]}'?" if close else f"; allowed: {', '.join(allowed)}"
                self.issue(join(path, key), f"unknown key{hint}")
        for key in missing:
            if key not in explained:
                self.issue(join(path, key), "required key is missing")
        return value

    def number(self, m: dict[str, Any], path: str, key: str, *, gt: float | None = None, ge: float | None = None,
               le: float | None = None, lt: float | None = None) -> float | None:
        """A finite real number within the given bounds (ints accepted, booleans not)."""
        if key not in m:
            return None
        return self.number_value(m[key], join(path, key), gt=gt, ge=ge, le=le, lt=lt)

    def number_value(self, v: Any, path: str, *, gt: float | None = None, ge: float | None = None,
                     le: float | None = None, lt: float | None = None) -> float | None:
        """Check one value as :meth:`number` does."""
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            self.issue(path, f"expected a number, got {describe(v)}")
            return None
        try:
            x = float(v)
        except OverflowError:
            self.issue(path, "number is far too large")
            return None
        if not math.isfinite(x):
            self.issue(path, f"must be a finite number, got {v!r}")
            return None
        for bound, ok, op in ((gt, lambda b: x > b, ">"), (ge, lambda b: x >= b, ">="),
                              (lt, lambda b: x < b, "<"), (le, lambda b: x <= b, "<=")):
            if bound is not None and not ok(bound):
                self.issue(path, f"must be {op} {_fmt(bound)}, got {_fmt(x)}")
                return None
        return x

    def integer(self, m: dict[str, Any], path: str, key: str, *, ge: int, le: int) -> int | None:
        """A whole number in ``[ge, le]`` (``10.0`` is not accepted: counts are written as ints)."""
        if key not in m:
            return None
        v, p = m[key], join(path, key)
        if isinstance(v, bool) or not isinstance(v, int):
            self.issue(p, f"expected a whole number, got {describe(v)}")
            return None
        if not ge <= v <= le:
            self.issue(p, f"must be between {ge} and {le}, got {v if abs(v) < 10**12 else 'a huge number'}")
            return None
        return v

    def boolean(self, m: dict[str, Any], path: str, key: str) -> bool | None:
        """``true`` or ``false``."""
        if key not in m:
            return None
        v = m[key]
        if not isinstance(v, bool):
            self.issue(join(path, key), f"expected true or false, got {describe(v)}")
            return None
        return v

    def string(self, m: dict[str, Any], path: str, key: str, *, max_len: int = 255) -> str | None:
        """A non-empty single-line string."""
        if key not in m:
            return None
        v, p = m[key], join(path, key)
        if not isinstance(v, str):
            self.issue(p, f"expected a string, got {describe(v)}")
            return None
        if not v.strip() or len(v) > max_len or any(c in v for c in "\n\r\x00"):
            self.issue(p, f"must be a non-empty single line of at most {max_len} characters")
            return None
        return v

    def name(self, m: dict[str, Any], path: str, key: str) -> str | None:
        """A name like ``rosbot2`` or ``platoon4-robot``."""
        if key not in m:
            return None
        return self.name_value(m[key], join(path, key))

    def name_value(self, v: Any, path: str) -> str | None:
        """Check one value as :meth:`name` does."""
        if not isinstance(v, str):
            self.issue(path, f"expected a name, got {describe(v)}")
            return None
        if len(v) > _MAX_NAME or not NAME_RE.fullmatch(v):
            self.issue(path, f"names are lower-case letters, digits, '_' and '-', starting with a letter, "
                             f"at most {_MAX_NAME} characters; got {describe(v)}")
            return None
        return v

    def choice(self, m: dict[str, Any], path: str, key: str, options: tuple[Any, ...]) -> Any:
        """One of ``options`` (compared exactly: ``true`` is not ``1``)."""
        if key not in m:
            return None
        v = m[key]
        if isinstance(v, bool) or v not in options or type(v) not in {type(o) for o in options}:
            shown = ", ".join(str(o) for o in options)
            self.issue(join(path, key), f"must be one of {shown}; got {describe(v)}")
            return None
        return v

    def num_list(self, m: dict[str, Any], path: str, key: str, *, min_len: int = 1, max_len: int = 1000,
                 **bounds: float) -> list[float] | None:
        """A list of numbers, each checked like :meth:`number`; None if any is bad."""
        if key not in m:
            return None
        v, p = m[key], join(path, key)
        if not isinstance(v, list):
            self.issue(p, f"expected a list of numbers, got {describe(v)}")
            return None
        if not min_len <= len(v) <= max_len:
            self.issue(p, f"expected {min_len} to {max_len} numbers, got {len(v)}")
            return None
        out = [self.number_value(x, join(p, i), **bounds) for i, x in enumerate(v)]
        return None if any(x is None for x in out) else out  # type: ignore[misc]
