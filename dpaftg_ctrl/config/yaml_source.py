"""Load YAML safely and remember where every key and value came from.

``yaml.safe_load`` alone loses line numbers, silently keeps the last of duplicated keys, expands aliases (a
765-byte "billion laughs" file took > 20 s and 1.5 GB), recurses once per nesting level (RecursionError on
deep brackets) and reads YAML 1.1 surprises as data (``port: 030200`` is octal 12416, ``plan_timeout: 1:30``
is 90, ``control_hz: yes`` is True). This module composes the node tree itself, with a bounded size and
depth and no anchors or aliases, and builds the data from that tree: every fault names its file, line and key
path on one line, and no input makes it hang or raise anything but :class:`ConfigError`. No YAML tag that
constructs Python objects is accepted: loading never executes code from the file.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from dpaftg_ctrl.config.errors import ConfigError, ConfigFault

__all__ = ["MAX_BYTES", "MAX_DEPTH", "YamlSource", "load_yaml", "parse_yaml"]

Path_ = tuple[str | int, ...]

MAX_BYTES = 1 << 20  # a config file is a few kB; anything this big is a mistake or an attack
MAX_DEPTH = 32  # nesting levels (mappings and sequences); the deepest shipped file has 5
MAX_NODES = 200_000

_TAG = "tag:yaml.org,2002:"
_SCALAR_TAGS = {f"{_TAG}{t}" for t in ("str", "int", "float", "bool", "null")}
_BOOL_WORDS = {"true": True, "false": False}
_LEADING_ZERO = re.compile(r"^[-+]?0[0-9_]+$")
# YAML 1.2 core numbers that the 1.1 resolver leaves as strings (1e5, +5e-3 without a dot): read as numbers
_CORE_FLOAT = re.compile(r"^[-+]?(\.[0-9]+|[0-9]+(\.[0-9]*)?)[eE][-+]?[0-9]+$")


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


class _Refused(yaml.MarkedYAMLError):
    """A construct this loader does not accept (raised while composing, with the mark of the event)."""


class _BoundedLoader(yaml.SafeLoader):
    """The safe loader's composer with anchors and aliases refused and the depth and node count bounded."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0
        self._nodes = 0

    def compose_node(self, parent: yaml.Node | None, index: Any) -> yaml.Node:
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent):
            raise _Refused(None, None, f"alias *{event.anchor} refused (config files take no anchors or "
                                       "aliases: write the value out)", event.start_mark)
        if getattr(event, "anchor", None) is not None:
            raise _Refused(None, None, f"anchor &{event.anchor} refused (config files take no anchors or "
                                       "aliases: write the value out)", event.start_mark)
        self._nodes += 1
        if self._nodes > MAX_NODES:
            raise _Refused(None, None, f"more than {MAX_NODES} values", event.start_mark)
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                raise _Refused(None, None, f"nested deeper than {MAX_DEPTH} levels", event.start_mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


@dataclass
class YamlSource:
    """Parsed YAML data plus a map from key path to the (1-based) line where it appears."""

    file: str
    data: Any
    lines: dict[Path_, int] = field(default_factory=dict)
    overrides: dict[Path_, str] = field(default_factory=dict)  # key path -> the ``--set`` item that wrote it

    def line_of(self, path: Sequence[str | int]) -> int | None:
        """Line of ``path``, or of its nearest ancestor present in the file (for missing keys)."""
        path = tuple(path)
        while True:
            if path in self.lines:
                return self.lines[path]
            if not path:
                return None
            path = path[:-1]

    def has(self, path: Sequence[str | int]) -> bool:
        """Whether ``path`` was written in the file (not filled in by a default)."""
        return tuple(path) in self.lines

    def override_of(self, path: Sequence[str | int]) -> str | None:
        """The ``--set`` item that wrote ``path`` or one of its ancestors (the nearest), if any."""
        path = tuple(path)
        for n in range(len(path), -1, -1):
            if path[:n] in self.overrides:
                return self.overrides[path[:n]]
        return None

    def fault(self, path: Sequence[str | int], reason: str) -> ConfigFault:
        """A fault at ``path``: at its file line, or naming the ``--set`` override that gave the value there. A
        fault of a section holding overridden values (a cross-field check) adds which overrides it holds."""
        path = tuple(path)
        override = self.override_of(path)
        if override is not None:
            return ConfigFault(self.file, None, path, _one_line(reason), override=override)
        below = [t for p, t in self.overrides.items() if p[:len(path)] == path]
        if below:
            reason = f"{reason} (with --set {', --set '.join(below)})"
        return ConfigFault(self.file, self.line_of(path), path, _one_line(reason))


class _Builder:
    """Builds Python data from a composed node tree, recording lines, refusing what would be misread."""

    def __init__(self, file: str) -> None:
        self.file = file
        self.lines: dict[Path_, int] = {}
        self.faults: list[ConfigFault] = []
        self._scalars = yaml.constructor.SafeConstructor()

    def fault(self, node: yaml.Node, path: Path_, reason: str) -> None:
        self.faults.append(ConfigFault(self.file, node.start_mark.line + 1, path, _one_line(reason)))

    def build(self, node: yaml.Node, path: Path_) -> Any:
        self.lines.setdefault(path, node.start_mark.line + 1)
        if isinstance(node, yaml.MappingNode):
            if node.tag != f"{_TAG}map":
                self.fault(node, path, f"refused YAML tag {node.tag}")
                return None
            out: dict[str, Any] = {}
            seen: dict[str, int] = {}
            for key_node, value_node in node.value:
                line = key_node.start_mark.line + 1
                if key_node.tag == f"{_TAG}merge":
                    self.faults.append(ConfigFault(self.file, line, path, "merge keys (<<) are refused"))
                    continue
                if not isinstance(key_node, yaml.ScalarNode) or key_node.tag not in _SCALAR_TAGS:
                    self.faults.append(ConfigFault(self.file, line, path, "keys must be plain scalars"))
                    continue
                key = key_node.value
                if key in seen:
                    self.faults.append(ConfigFault(self.file, line, (*path, key),
                                                   f"duplicate key (first given on line {seen[key]})"))
                    continue
                seen[key] = line
                self.lines[(*path, key)] = line
                out[key] = self.build(value_node, (*path, key))
            return out
        if isinstance(node, yaml.SequenceNode):
            if node.tag != f"{_TAG}seq":
                self.fault(node, path, f"refused YAML tag {node.tag}")
                return None
            items = []
            for i, item in enumerate(node.value):
                self.lines[(*path, i)] = item.start_mark.line + 1
                items.append(self.build(item, (*path, i)))
            return items
        return self._scalar(node, path)

    def _scalar(self, node: yaml.ScalarNode, path: Path_) -> Any:
        tag, text = node.tag, node.value
        if tag not in _SCALAR_TAGS:
            self.fault(node, path, f"refused YAML tag {tag} (write a plain value, or quote text)")
            return None
        plain = node.style is None  # quoted scalars are strings, whatever they look like
        if tag == f"{_TAG}str" and plain and _CORE_FLOAT.match(text):
            return float(text)
        if tag == f"{_TAG}bool":
            if plain and text.lower() not in _BOOL_WORDS:
                self.fault(node, path, f"'{text}' is a YAML 1.1 boolean: write true or false (or quote the text)")
                return None
            return _BOOL_WORDS.get(text.lower(), False)
        if tag in (f"{_TAG}int", f"{_TAG}float") and plain:
            body = text.lstrip("+-")
            if ":" in text:
                self.fault(node, path, f"'{text}' is a YAML 1.1 sexagesimal number: write the value out "
                                       "(e.g. 90 for 1:30) or quote the text")
                return None
            if "_" in text or (tag == f"{_TAG}int" and (_LEADING_ZERO.match(text) or body[:2] in ("0b", "0o"))):
                self.fault(node, path, f"'{text}' would be read as a YAML 1.1 octal/binary/grouped number: "
                                       "write a plain decimal (or quote the text)")
                return None
        try:
            return self._scalars.construct_object(node, deep=False)
        except (yaml.YAMLError, ValueError, OverflowError) as exc:
            self.fault(node, path, f"cannot read value '{text}': {exc}")
            return None


def load_yaml(path: str | Path) -> YamlSource:
    """Read ``path`` into a :class:`YamlSource`. Raises :class:`ConfigError` on I/O or syntax faults."""
    file = str(path)
    try:
        with open(path, "rb") as fh:
            raw = fh.read(MAX_BYTES + 1)
    except OSError as exc:
        raise ConfigError([ConfigFault(file, None, (), f"cannot read file: {exc.strerror or exc}")]) from exc
    if len(raw) > MAX_BYTES:
        raise ConfigError([ConfigFault(file, None, (), f"file larger than {MAX_BYTES} bytes: not a config file")])
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[:exc.start].count(b"\n") + 1
        raise ConfigError([ConfigFault(file, line, (), f"not UTF-8 text (byte {exc.start})")]) from None
    return parse_yaml(text, file)


def parse_yaml(text: str, file: str = "<string>") -> YamlSource:
    if len(text) > MAX_BYTES:
        raise ConfigError([ConfigFault(file, None, (), f"text longer than {MAX_BYTES} characters: not a config")])
    try:
        root = yaml.compose(text, Loader=_BoundedLoader)
    except _Refused as exc:
        mark = exc.problem_mark
        raise ConfigError([ConfigFault(file, mark.line + 1 if mark else None, (), _one_line(exc.problem))]) \
            from None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark is not None else None
        reason = f"YAML syntax error: {exc.problem or exc}"
        if exc.context:
            reason += f" ({exc.context})"
        raise ConfigError([ConfigFault(file, line, (), _one_line(reason))]) from None
    except yaml.YAMLError as exc:
        raise ConfigError([ConfigFault(file, None, (), _one_line(f"YAML error: {exc}"))]) from None
    except (RecursionError, MemoryError) as exc:  # defence in depth: the composer bounds depth and size
        raise ConfigError([ConfigFault(file, None, (), f"YAML too deep or too large ({type(exc).__name__})")]) \
            from None
    if root is None:
        raise ConfigError([ConfigFault(file, 1, (), "the file is empty")])
    builder = _Builder(file)
    data = builder.build(root, ())
    if builder.faults:
        raise ConfigError(builder.faults)
    return YamlSource(file, data, builder.lines)
