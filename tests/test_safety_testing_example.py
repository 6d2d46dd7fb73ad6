"""The worked example of docs/safety-testing.md runs: the files the page shows are the example's files, the
example's own tests pass with the dpaftg_shield plugin, and verify-shield passes on its cell (few cases)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
import shield_example

from dpaftg_ctrl.cli import main

DOC = shield_example.ROOT / "docs" / "safety-testing.md"


@pytest.fixture(scope="module")
def example(tmp_path_factory: pytest.TempPathFactory):
    root = tmp_path_factory.mktemp("entry_points")
    added = shield_example.install(root)
    yield [str(root), str(shield_example.EXAMPLE)]
    for p in added:
        sys.path.remove(p)


def test_the_page_shows_the_example_files_verbatim() -> None:
    text = DOC.read_text()
    shown = dict(re.findall(r"`(docs/examples/keepout/[^`]+)`:\n\n```[a-z]+\n(.*?)```\n", text, flags=re.S))
    files = {str(p.relative_to(shield_example.ROOT)) for p in shield_example.EXAMPLE.rglob("*")
             if p.is_file() and p.suffix in (".py", ".toml", ".yaml") and p.name != "__init__.py"}
    assert set(shown) == files
    for rel, body in shown.items():
        assert (shield_example.ROOT / rel).read_text() == body, rel


def test_the_examples_own_tests_pass_with_the_plugin(example) -> None:
    run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests"],
                         cwd=shield_example.EXAMPLE, env=shield_example.env(example), capture_output=True,
                         text=True, timeout=900, check=False)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-2000:]
    assert "3 passed" in run.stdout


def test_verify_shield_passes_on_the_examples_cell(example, tmp_path: Path) -> None:
    assert main(["verify-shield", "--cell", str(shield_example.CELL), "--cases", "6", "--report", str(tmp_path),
                 "--no-progress"]) == 0
    data = json.loads((tmp_path / "report.json").read_text())
    assert data["user_limits"] == ["keep_out_box: keep_out[chisel_arm]"]
    props = {p["name"]: p for p in data["properties"]}
    assert props["keep_out[chisel_arm]:approach"]["passed"] and props["keep_out[chisel_arm]:approach"]["cases"] == 6
    assert props["arm_distance_rollouts"]["not_applicable"] == "fewer than two arms"
