"""Read one YAML file defensively: size cap, no aliases, no duplicate keys, one document.

Config files may come from anywhere (a shared repo, a USB stick on the robot),
so reading them must be cheap and predictable whatever the bytes are:

- files over :data:`MAX_BYTES` are refused before parsing;
- anchors and aliases are refused while composing, so alias bombs
  ("billion laughs") never expand and a value is always written where it is used;
- merge keys (``<<``) and duplicate keys are refused, because both silently
  decide which of two values wins;
- nesting deeper than :data:`MAX_DEPTH` is refused (no recursion blow-up);
- ``1e-3`` and ``1e308`` read as numbers (YAML 1.2 style), not as strings as
  plain YAML 1.1 would have it, so the range checks see them.

Every problem becomes a :class:`ConfigIssue`; nothing else escapes.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import yaml
from yaml.events import AliasEvent
from yaml.nodes import MappingNode, Node, ScalarNode

from hw_config.issues import ConfigError, ConfigIssue

__all__ = ["MAX_BYTES", "MAX_DEPTH", "read_yaml", "parse_yaml"]

MAX_BYTES = 1 << 20
MAX_DEPTH = 24
MAX_INT_CHARS = 100  # longest integer literal accepted (digits, sign, underscores)
_MERGE_TAG = "tag:yaml.org,2002:merge"


class _Reject(Exception):
    """A structural refusal found while composing, with the key path where it happened."""

    def __init__(self, path: str, reason: str) -> None:
        super().__init__(reason)
        self.path = path
        self.reason = reason


def _child(base: str, index: Any) -> str:
    if isinstance(index, int):
        return f"{base}[{index}]"
    name = index.value if isinstance(index, ScalarNode) else "?"
    return f"{base}.{name}" if base else str(name)


def _where(mark: Any) -> str:
    return f"line {mark.line + 1}, column {mark.column + 1}" if mark is not None else "unknown position"


class _StrictLoader(yaml.SafeLoader):
    """SafeLoader that tracks key paths and refuses aliases, anchors, merges and duplicates."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._stack: list[str] = []
        self.node_paths: dict[int, str] = {}
        self.lines: dict[str, int] = {}

    def compose_node(self, parent: Node | None, index: Any) -> Node | None:  # type: ignore[override]
        path = "" if parent is None else (f"{self._stack[-1]} (a key)" if index is None else _child(self._stack[-1], index))
        event = self.peek_event()
        if isinstance(event, AliasEvent) or getattr(event, "anchor", None):
            raise _Reject(path or "(top)", f"YAML anchors and aliases are not allowed, write the value out "
                                           f"({_where(event.start_mark)})")
        if len(self._stack) >= MAX_DEPTH:
            raise _Reject(path, f"nested deeper than {MAX_DEPTH} levels ({_where(event.start_mark)})")
        if index is not None:
            self.lines.setdefault(path, event.start_mark.line + 1)
        self._stack.append(path)
        try:
            node = super().compose_node(parent, index)
        finally:
            self._stack.pop()
        self.node_paths[id(node)] = path
        return node

    def construct_mapping(self, node: MappingNode, deep: bool = False) -> dict[Any, Any]:  # type: ignore[override]
        seen: dict[Any, int] = {}
        base = self.node_paths.get(id(node), "")
        for key_node, _ in node.value:
            if key_node.tag == _MERGE_TAG:
                raise _Reject(base or "(top)", f"merge keys (<<) are not allowed ({_where(key_node.start_mark)})")
            key = self.construct_object(key_node, deep=True)
            try:
                first = seen.get(key)
            except TypeError:
                continue  # unhashable: SafeConstructor reports it below
            if first is not None:
                raise _Reject(_child(base, key_node), f"duplicate key (first at line {first}, "
                                                      f"again at line {key_node.start_mark.line + 1})")
            seen[key] = key_node.start_mark.line + 1
        return super().construct_mapping(node, deep=deep)


def _construct_int(loader: _StrictLoader, node: Any) -> int:
    """Integers as SafeConstructor reads them, but refuse absurd lengths before ``int()``
    does (CPython raises ValueError past 4300 digits; no config value needs 30)."""
    if len(str(node.value)) > MAX_INT_CHARS:
        raise _Reject(loader.node_paths.get(id(node), "(top)"),
                      f"integer of {len(str(node.value))} characters is too large ({_where(node.start_mark)})")
    return yaml.constructor.SafeConstructor.construct_yaml_int(loader, node)


_StrictLoader.add_constructor("tag:yaml.org,2002:int", _construct_int)


# YAML 1.2 floats without a dot ("1e-3") or with an unsigned exponent ("2.5e3").
_StrictLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)


def _one_line(exc: Exception) -> str:
    text = " ".join(str(exc).split())
    return f"malformed YAML: {text[:200]}"


def parse_yaml(text: str, file: str) -> tuple[Any, dict[str, int]]:
    """Parse ``text``; return the data and a ``key path -> line`` map. Raises :class:`ConfigError`."""
    try:
        loader = _StrictLoader(text)
    except yaml.YAMLError as exc:  # ReaderError: control characters
        raise ConfigError([ConfigIssue(file, "(yaml)", _one_line(exc))]) from None
    try:
        node = loader.get_single_node()
        data = None if node is None else loader.construct_document(node)
    except _Reject as exc:
        raise ConfigError([ConfigIssue(file, exc.path, exc.reason)]) from None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        what = exc.problem or exc.context or "invalid YAML"
        raise ConfigError([ConfigIssue(file, "(yaml)", f"malformed YAML at {_where(mark)}: {what}")]) from None
    except yaml.YAMLError as exc:  # ReaderError (control characters) and the like
        raise ConfigError([ConfigIssue(file, "(yaml)", _one_line(exc))]) from None
    except RecursionError:
        raise ConfigError([ConfigIssue(file, "(yaml)", "nested too deeply")]) from None
    finally:
        loader.dispose()
    return data, loader.lines


def _read_text(path: Path, file: str) -> str:
    def fail(reason: str) -> ConfigError:
        return ConfigError([ConfigIssue(file, "(file)", reason)])

    try:
        if not path.exists():
            raise fail("no such file")
        if not path.is_file():
            raise fail("not a regular file" + (" (it is a directory)" if path.is_dir() else ""))
        with path.open("rb") as fh:
            raw = fh.read(MAX_BYTES + 1)
    except OSError as exc:
        raise fail(f"cannot read: {exc.strerror or exc}") from None
    if len(raw) > MAX_BYTES:
        raise fail(f"larger than {MAX_BYTES // 1024} KiB; config files are small text files")
    if b"\x00" in raw:
        raise fail("binary data (NUL bytes), not a YAML text file")
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise fail(f"not UTF-8 text (bad byte at offset {exc.start})") from None


def read_yaml(path: str | Path) -> tuple[Any, dict[str, int]]:
    """Read and parse the file at ``path``. Raises :class:`ConfigError` naming the file as given."""
    file = str(path)
    return parse_yaml(_read_text(Path(path), file), file)
