"""Checkpoint files on disk: a truncated, empty or bit-flipped weights file, non-finite weights or a garbled
config.json is refused with a CheckpointError naming the file, by the loader and by `run`, `sim` and `eval`
(exit 2, one line, no traceback)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
import torch

from dpaftg_ctrl.cli import main
from dpaftg_ctrl.policies.checkpoint import META, WEIGHTS, CheckpointError, read_checkpoint, write_checkpoint

SHIPPED = Path("policies/shipped/dpaftg")
CELL = "configs/cells/sim_pair.yaml"


@pytest.fixture(scope="module")
def good(tmp_path_factory) -> Path:
    """The shipped checkpoint written again by write_checkpoint (which records the weights' SHA-256)."""
    meta, tensors = read_checkpoint(SHIPPED)
    meta = {k: v for k, v in meta.items() if k not in ("format_version", "weights_sha256")}
    return write_checkpoint(tmp_path_factory.mktemp("ckpt") / "good", tensors, meta)


def _truncated(p: Path) -> str:
    raw = (p / WEIGHTS).read_bytes()
    (p / WEIGHTS).write_bytes(raw[: len(raw) // 2])
    return WEIGHTS


def _empty(p: Path) -> str:
    (p / WEIGHTS).write_bytes(b"")
    return WEIGHTS


def _flip_in_header(p: Path) -> str:
    raw = bytearray((p / WEIGHTS).read_bytes())
    raw[12] ^= 0x40  # inside the JSON header
    (p / WEIGHTS).write_bytes(bytes(raw))
    return WEIGHTS


def _flip_in_data(p: Path) -> str:
    raw = bytearray((p / WEIGHTS).read_bytes())
    raw[len(raw) - 1000] ^= 0x01  # one low mantissa bit of some weight: still a finite number
    (p / WEIGHTS).write_bytes(bytes(raw))
    return WEIGHTS


def _non_finite(p: Path) -> str:
    meta, tensors = read_checkpoint(p)
    name = sorted(k for k, t in tensors.items() if t.is_floating_point())[0]
    tensors[name] = tensors[name].clone()
    tensors[name].view(-1)[0] = float("nan")
    write_checkpoint(p, tensors, {k: v for k, v in meta.items() if k not in ("format_version", "weights_sha256")})
    return WEIGHTS


def _garbled_meta(p: Path) -> str:
    (p / META).write_bytes(b"\xff\xfe{" + (p / META).read_bytes()[3:])
    return META


CORRUPTIONS: dict[str, Callable[[Path], str]] = {
    "truncated": _truncated, "empty": _empty, "bit_flip_header": _flip_in_header, "bit_flip_data": _flip_in_data,
    "non_finite": _non_finite, "garbled_config": _garbled_meta}
WHY = {"truncated": "not a readable safetensors", "empty": "not a readable safetensors",
       "bit_flip_header": "not a readable safetensors|SHA-256", "bit_flip_data": "SHA-256",
       "non_finite": "NaN or inf", "garbled_config": "not valid JSON"}


@pytest.fixture(scope="module")
def broken(good: Path, tmp_path_factory) -> dict[str, tuple[Path, Path]]:
    """Copies of ``good`` broken each way, made once: how -> (checkpoint directory, the file at fault)."""
    root = tmp_path_factory.mktemp("broken")
    out = {}
    for how, corrupt in CORRUPTIONS.items():
        path = root / how
        shutil.copytree(good, path)
        out[how] = (path, path / corrupt(path))
    return out


def test_the_written_checkpoint_records_its_weights_hash_and_loads(good: Path) -> None:
    meta, tensors = read_checkpoint(good)
    assert len(meta["weights_sha256"]) == 64 and tensors
    read_checkpoint(SHIPPED)  # one written before the hash existed still loads (its other checks apply)


@pytest.mark.parametrize("how", sorted(CORRUPTIONS))
def test_the_loader_refuses_it_naming_the_file(broken, how: str) -> None:
    path, at_fault = broken[how]
    with pytest.raises(CheckpointError, match=WHY[how]) as info:
        read_checkpoint(path)
    assert str(at_fault) in str(info.value)


def _command(name: str, ckpt: Path, tmp_path: Path) -> list[str]:
    if name == "run":
        return ["run", "--cell", CELL, "--policy", str(ckpt), "--duration", "0.1"]
    if name == "sim":
        return ["sim", "--cell", CELL, "--policy", str(ckpt), "--out", str(tmp_path / "sim"), "--quiet"]
    protocol = tmp_path / "protocol.yaml"
    protocol.write_text(f"methods: {{Broken: {ckpt}}}\n")
    return ["eval", "--cell", CELL, "--protocol", str(protocol), "--out", str(tmp_path / "eval"), "--quick",
            "--quiet"]


@pytest.mark.parametrize("command", ["run", "sim", "eval"])
@pytest.mark.parametrize("how", sorted(CORRUPTIONS))
def test_every_command_refuses_it_with_exit_2(broken, tmp_path: Path, capsys, command: str, how: str) -> None:
    path, at_fault = broken[how]
    assert main(_command(command, path, tmp_path)) == 2  # (an exception escaping main would fail the test)
    err = capsys.readouterr().err
    assert str(at_fault) in err and err.count("\n") <= 2, err
    assert not (tmp_path / "eval" / "results.json").exists() and not (tmp_path / "sim" / "results.json").exists()


def test_the_installed_command_prints_one_line_and_no_traceback(broken, tmp_path: Path) -> None:
    path, at_fault = broken["non_finite"]
    proc = subprocess.run([sys.executable, "-m", "dpaftg_ctrl", *_command("run", path, tmp_path)],
                          check=False, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and str(at_fault) in proc.stderr and "NaN or inf" in proc.stderr
    assert json.loads((path / META).read_text())["weights_sha256"]  # (the corruption kept a valid hash)
    assert torch.__version__  # the learning extra is what loads checkpoints
