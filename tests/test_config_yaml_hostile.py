"""The YAML loader cannot be turned against us: aliases, deep nesting, huge files and YAML 1.1 surprises are
refused fast, each with one line of ``FILE:LINE: key: reason``, never a traceback or a hang."""

from __future__ import annotations

import resource
from pathlib import Path

import pytest

from dpaftg_ctrl.config import ConfigError, parse_cell_config
from dpaftg_ctrl.config.yaml_source import MAX_BYTES, load_yaml, parse_yaml

BILLION_LAUGHS = "\n".join(
    ["a: &a [lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
    + [f"{chr(98 + i)}: &{chr(98 + i)} [*{chr(97 + i)}, *{chr(97 + i)}, *{chr(97 + i)}, *{chr(97 + i)}, "
       f"*{chr(97 + i)}, *{chr(97 + i)}, *{chr(97 + i)}, *{chr(97 + i)}, *{chr(97 + i)}]" for i in range(8)])


def _refused(text: str) -> ConfigError:
    # refused before anything expands: memory is the check (a timed assertion would fail on a loaded machine)
    with pytest.raises(ConfigError) as info:
        parse_yaml(text, "cell.yaml")
    for line in str(info.value).splitlines():
        assert line.startswith("cell.yaml:")
    return info.value


def test_billion_laughs_is_refused_at_the_first_anchor_fast_and_small() -> None:
    assert len(BILLION_LAUGHS) < 800
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    err = _refused(BILLION_LAUGHS)
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 100_000  # kB
    assert err.faults[0].line == 1 and "anchor" in err.faults[0].reason


def test_a_recursive_alias_is_refused() -> None:
    err = _refused("a: &x [*x]\n")
    assert "anchor" in err.faults[0].reason or "alias" in err.faults[0].reason


@pytest.mark.parametrize("opener,closer", [("[", "]"), ("{a: ", "}")])
def test_deep_nesting_is_refused_without_recursion_error(opener: str, closer: str) -> None:
    err = _refused("x: " + opener * 50_000 + closer * 50_000 + "\n")
    assert "nested deeper" in err.faults[0].reason


def test_an_oversized_file_is_refused_before_parsing(tmp_path) -> None:
    path = tmp_path / "big.yaml"
    path.write_text("a: 1\n" + "# " + "x" * MAX_BYTES + "\n")
    with pytest.raises(ConfigError, match="larger than"):
        load_yaml(path)


def test_bytes_that_are_not_utf8_are_a_fault_not_a_traceback(tmp_path) -> None:
    path = tmp_path / "bin.yaml"
    path.write_bytes(b"name: x\nrobots: \xff\xfe\n")
    with pytest.raises(ConfigError, match="not UTF-8") as info:
        load_yaml(path)
    assert info.value.faults[0].line == 2


@pytest.mark.parametrize("value,words", [
    ("030200", "octal"), ("0b101", "octal"), ("1_000", "grouped"), ("1:30", "sexagesimal"),
    ("1:30.5", "sexagesimal"), ("yes", "YAML 1.1 boolean"), ("off", "YAML 1.1 boolean"), ("On", "boolean"),
])
def test_yaml_1_1_surprises_are_refused_not_misread(value: str, words: str) -> None:
    err = _refused(f"name: x\nport: {value}\n")
    assert err.faults[0].line == 2 and err.faults[0].path == ("port",) and words in err.faults[0].reason


def test_quoted_values_stay_text_and_plain_core_numbers_are_numbers() -> None:
    src = parse_yaml("a: '030200'\nb: \"yes\"\nc: 1e5\nd: -2.5E-3\ne: 0x1F\nf: true\ng: 1.0e3\n")
    assert src.data == {"a": "030200", "b": "yes", "c": 1e5, "d": -2.5e-3, "e": 31, "f": True, "g": 1000.0}


@pytest.mark.parametrize("text", ["x: !!set {a, b}\n", "x: !!binary aGk=\n", "x: !!timestamp 2001-12-14\n",
                                  "x: !!python/name:os.system\n", "x: 2001-12-14\n", "<<: {a: 1}\n",
                                  "x: !custom 3\n", "? [a, b]\n: 1\n"])
def test_other_tags_merge_keys_and_complex_keys_are_refused(text: str) -> None:
    _refused(text)


def test_a_boolean_where_a_number_belongs_is_refused_with_its_key() -> None:
    text = Path("configs/cells/sim_pair.yaml").read_text().replace("control_hz: 60", "control_hz: true")
    with pytest.raises(ConfigError) as info:
        parse_cell_config(text, "cell.yaml")
    fault = info.value.faults[0]
    assert fault.path == ("rates", "control_hz") and fault.line == 6 and "boolean" in fault.reason


def test_insecure_listening_is_named_and_loopback_or_tls_is_not() -> None:
    from dpaftg_ctrl.config.bus import insecure_endpoints

    assert insecure_endpoints(("tcp/127.0.0.1:0", "tcp/[::1]:7447", "tls/0.0.0.0:7447", "tcp/localhost:1")) == []
    assert insecure_endpoints(("tcp/0.0.0.0:7447", "udp/192.168.1.2:7447")) == ["tcp/0.0.0.0:7447",
                                                                                "udp/192.168.1.2:7447"]
