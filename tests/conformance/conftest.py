"""Collects every ``impl_*.py`` module's HARNESSES and parametrises the suite over them."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

from harness import HarnessFactory  # noqa: E402


def _collect() -> dict[str, list[HarnessFactory]]:
    out: dict[str, list[HarnessFactory]] = {"robot": [], "force_sensor": [], "camera": [], "gripper": []}
    for path in sorted(HERE.glob("impl_*.py")):
        module = importlib.import_module(path.stem)
        for kind, factories in getattr(module, "HARNESSES", {}).items():
            out[kind].extend(factories)
    return out


IMPLEMENTATIONS = _collect()


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    for kind, factories in IMPLEMENTATIONS.items():
        fixture = f"{kind}_harness"
        if fixture in metafunc.fixturenames:
            metafunc.parametrize(fixture, factories, ids=[f.name for f in factories], indirect=True)
    if "any_harness" in metafunc.fixturenames:
        params = [(kind, f) for kind, fs in IMPLEMENTATIONS.items() for f in fs]
        metafunc.parametrize("any_harness", [f for _, f in params], ids=[f"{k}-{f.name}" for k, f in params],
                             indirect=True)


def _harness(request: pytest.FixtureRequest):
    with request.param() as h:
        yield h


robot_harness = pytest.fixture(_harness, name="robot_harness")
force_sensor_harness = pytest.fixture(_harness, name="force_sensor_harness")
camera_harness = pytest.fixture(_harness, name="camera_harness")
gripper_harness = pytest.fixture(_harness, name="gripper_harness")
any_harness = pytest.fixture(_harness, name="any_harness")
