"""Load YAML safely and remember where every key and value came from.

``yaml.safe_load`` alone loses line numbers and silently keeps the last of duplicated keys; this module
composes the node tree first, so that every fault can name its line, and refuses duplicate keys. No YAML tag
that constructs Python objects is accepted (safe loader only): loading never executes code from the file.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from dpaftg_ctrl.config.errors import ConfigError, ConfigFault

__all__ = ["YamlSource", "load_yaml"]

Path_ = tuple[str | int, ...]


@dataclass
class YamlSource:
    """Parsed YAML data plus a map from key path to the (1-based) line where it appears."""

    file: str
    data: Any
    lines: dict[Path_, int] = field(default_factory=dict)

    def line_of(self, path: Sequence[str | int]) -> int | None:
        """Line of ``path``, or of its nearest ancestor present in the file (for missing keys)."""
        path = tuple(path)
        while True:
            if path in self.lines:
                return self.lines[path]
            if not path:
                return None
            path = path[:-1]

    def fault(self, path: Sequence[str | int], reason: str) -> ConfigFault:
        return ConfigFault(self.file, self.line_of(path), tuple(path), reason)


def _walk(node: yaml.Node, path: Path_, lines: dict[Path_, int], faults: list[ConfigFault], file: str) -> None:
    lines.setdefault(path, node.start_mark.line + 1)
    if isinstance(node, yaml.MappingNode):
        seen: dict[Any, int] = {}
        for key_node, value_node in node.value:
            if not isinstance(key_node, yaml.ScalarNode):
                faults.append(ConfigFault(file, key_node.start_mark.line + 1, path, "keys must be plain scalars"))
                continue
            key = key_node.value
            line = key_node.start_mark.line + 1
            if key in seen:
                faults.append(ConfigFault(file, line, (*path, key),
                                          f"duplicate key (first given on line {seen[key]})"))
                continue
            seen[key] = line
            lines[(*path, key)] = line
            _walk(value_node, (*path, key), lines, faults, file)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            lines[(*path, i)] = item.start_mark.line + 1
            _walk(item, (*path, i), lines, faults, file)


def load_yaml(path: str | Path) -> YamlSource:
    """Read ``path`` into a :class:`YamlSource`. Raises :class:`ConfigError` on I/O or syntax faults."""
    file = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError([ConfigFault(file, None, (), f"cannot read file: {exc.strerror or exc}")]) from exc
    return parse_yaml(text, file)


def parse_yaml(text: str, file: str = "<string>") -> YamlSource:
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark is not None else None
        reason = f"YAML syntax error: {exc.problem or exc}"
        if exc.context:
            reason += f" ({exc.context})"
        raise ConfigError([ConfigFault(file, line, (), reason)]) from exc
    except yaml.YAMLError as exc:
        raise ConfigError([ConfigFault(file, None, (), f"YAML error: {exc}")]) from exc
    if root is None:
        raise ConfigError([ConfigFault(file, 1, (), "the file is empty")])
    lines: dict[Path_, int] = {}
    faults: list[ConfigFault] = []
    _walk(root, (), lines, faults, file)
    if faults:
        raise ConfigError(faults)
    try:
        data = yaml.safe_load(text)
    except yaml.constructor.ConstructorError as exc:  # e.g. a !!python/object tag
        mark = exc.problem_mark
        raise ConfigError([ConfigFault(file, mark.line + 1 if mark else None, (),
                                       f"refused YAML tag: {exc.problem}")]) from exc
    except yaml.YAMLError as exc:
        raise ConfigError([ConfigFault(file, None, (), f"YAML error: {exc}")]) from exc
    return YamlSource(file, data, lines)
