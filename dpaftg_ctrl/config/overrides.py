"""``--set key.path=value``: command-line overrides of a config file, validated exactly like the file.

An override replaces (or adds) one value in the parsed YAML data before validation. Its value is read by the
same bounded YAML loader as a file (``abc`` is text, ``[1, 2]`` a list, ``yes`` refused), and every fault at
or below an overridden key names the override instead of a file line::

    --set safety.acceleration_limit=abc: safety.acceleration_limit: Input should be a valid number (got 'abc')

Key paths are dotted; a list item is picked by its index (``robots[0].initial_q`` or ``robots.0.initial_q``)
or, in a list of named entries (devices), by its ``name`` (``robots.chisel_arm.initial_q``).
"""

from __future__ import annotations

import argparse
import copy
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from dpaftg_ctrl.config.errors import ConfigError, ConfigFault
from dpaftg_ctrl.config.yaml_source import YamlSource, parse_yaml

__all__ = ["Override", "add_set_argument", "apply_overrides", "parse_override"]

_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_\-]*|[0-9]+")
_PART = re.compile(r"\.?([^.\[\]]+)|\[([0-9]+)\]")


@dataclass(frozen=True)
class Override:
    """One ``--set`` item: the key path as written (names and digits) and the value's text."""

    text: str  # the whole item, as the user wrote it
    keys: tuple[str, ...]
    value: str

    def fault(self, reason: str, path: Sequence[str | int] = ()) -> ConfigFault:
        return ConfigFault("", None, tuple(path) or self.keys, reason, override=self.text)


def parse_override(text: str) -> Override:
    """``key.path=value`` -> Override; a malformed item raises ConfigError naming it."""
    key, sep, value = text.partition("=")
    key = key.strip()
    bad = ConfigError([ConfigFault("", None, (), "expected KEY.PATH=VALUE (e.g. safety.force_limit=30)",
                                   override=text)])
    if not sep or not key:
        raise bad
    keys: list[str] = []
    pos = 0
    while pos < len(key):
        m = _PART.match(key, pos)
        if m is None or (pos == 0 and key.startswith(".")):
            raise bad
        part = m.group(1) if m.group(1) is not None else m.group(2)
        if not _KEY.fullmatch(part):
            raise bad
        keys.append(part)
        pos = m.end()
    return Override(text, tuple(keys), value)


def _value(ov: Override) -> Any:
    if not ov.value.strip():
        return None  # ``key=`` : null, as an empty YAML value is
    try:
        return parse_yaml(ov.value, f"--set {ov.text}").data
    except ConfigError as exc:
        raise ConfigError([ov.fault(f.reason) for f in exc.faults]) from None


def _resolve(data: Any, ov: Override) -> tuple[Any, str | int, tuple[str | int, ...]]:
    """The container that holds the override's last key, that key, and the key path in the data."""
    path: list[str | int] = []
    cur = data
    for i, key in enumerate(ov.keys):
        last = i == len(ov.keys) - 1
        if isinstance(cur, list):
            if key.isdigit():
                idx = int(key)
                if idx >= len(cur):
                    raise ConfigError([ov.fault(f"index {idx} beyond the {len(cur)} items of the list", path)])
            else:
                named = [j for j, item in enumerate(cur) if isinstance(item, dict) and item.get("name") == key]
                if not named:
                    names = [item.get("name") for item in cur if isinstance(item, dict) and "name" in item]
                    raise ConfigError([ov.fault(f"no item named '{key}' in the list (names: {names})", path)])
                idx = named[0]
            if last:
                return cur, idx, (*path, idx)
            path.append(idx)
            cur = cur[idx]
        elif isinstance(cur, dict):
            if last:
                return cur, key, (*path, key)
            if cur.get(key) is None:
                cur[key] = {}  # a section the file leaves to its defaults
            path.append(key)
            cur = cur[key]
        else:
            raise ConfigError([ov.fault(f"'{key}' is below a {type(cur).__name__} value, not a mapping or list",
                                        path)])
    raise AssertionError("unreachable: an override has at least one key")


def apply_overrides(source: YamlSource, overrides: Sequence[str | Override]) -> YamlSource:
    """A copy of ``source`` with the overrides applied in order (a later one wins) and their paths recorded,
    so that its faults name them. Raises ConfigError for a malformed item, a value the loader refuses or a
    path that leads nowhere."""
    if not overrides:
        return source
    if not isinstance(source.data, dict):
        return source  # validation refuses the file itself
    data = copy.deepcopy(source.data)
    marks = dict(source.overrides)
    faults: list[ConfigFault] = []
    for item in overrides:
        try:
            ov = item if isinstance(item, Override) else parse_override(item)
            value = _value(ov)
            holder, key, path = _resolve(data, ov)
        except ConfigError as exc:
            faults += exc.faults
            continue
        holder[key] = value
        marks = {p: t for p, t in marks.items() if p[:len(path)] != path}  # a later override replaces
        marks[path] = ov.text
    if faults:
        raise ConfigError(faults)
    return YamlSource(source.file, data, dict(source.lines), marks)


def add_set_argument(p: argparse.ArgumentParser, target: str = "the cell file") -> None:
    """The ``--set KEY.PATH=VALUE`` option (into ``args.overrides``) of a command that reads ``target``."""
    p.add_argument("--set", action="append", default=[], dest="overrides", metavar="KEY.PATH=VALUE",
                   help=f"override one value of {target} (repeatable; e.g. safety.force_limit=30, "
                        "robots.chisel_arm.initial_q=[0,0.7,0,-1.3,0,1.1,0]), validated like the file")
