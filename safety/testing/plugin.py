"""The pytest plugin ``dpaftg_shield`` (entry point ``pytest11``): fixtures that build a cell's shield.

Installed with the package, it is active in every pytest run of the environment (``-p no:dpaftg_shield``
turns it off). The cell comes from ``--shield-cell PATH``, the ini option ``shield_cell``, or a
``shield_cell_path`` fixture of your own (it wins over both):

- ``shield``: the ``ShieldKit`` of the cell (filter, monitor, independent references; built once per session
  and per cell; reset it, ``shield.reset()``, where a test depends on no history);
- ``shield_cell``, ``shield_filter``, ``shield_monitor``: its config, filter and monitor;
- ``shield_kit_for``: a factory, ``shield_kit_for(path)``, for tests over several cells.

Nothing heavy is imported until a fixture is used, so the plugin costs nothing to other tests.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

if TYPE_CHECKING:
    from collections.abc import Callable

    from dpaftg_ctrl.safety.testing.kit import ShieldKit

_KITS: dict[str, Any] = {}


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("dpaftg_shield", "dpaftg safety shield")
    group.addoption("--shield-cell", metavar="PATH", default=None,
                    help="cell file whose shield the dpaftg_shield fixtures build")
    parser.addini("shield_cell", "cell file whose shield the dpaftg_shield fixtures build", default="")


def kit_for(path: str | Path) -> ShieldKit:
    """The ``ShieldKit`` of a cell file, built once per process and path."""
    from dpaftg_ctrl.safety.testing.kit import ShieldKit

    key = str(Path(path).resolve())
    if key not in _KITS:
        _KITS[key] = ShieldKit.from_path(path)
    return _KITS[key]


@pytest.fixture(scope="session")
def shield_cell_path(pytestconfig: pytest.Config) -> Path:
    """The cell file: ``--shield-cell``, else the ``shield_cell`` ini option (relative to the rootdir)."""
    value = pytestconfig.getoption("--shield-cell") or pytestconfig.getini("shield_cell")
    if not value:
        pytest.fail("no cell for the shield fixtures: pass --shield-cell PATH, set the ini option 'shield_cell', "
                    "or define a 'shield_cell_path' fixture")
    path = Path(value)
    return path if path.is_absolute() or path.exists() else pytestconfig.rootpath / path


@pytest.fixture(scope="session")
def shield_kit_for() -> Callable[[str | Path], ShieldKit]:
    return kit_for


@pytest.fixture(scope="session")
def shield(shield_cell_path: Path) -> ShieldKit:
    return kit_for(shield_cell_path)


@pytest.fixture(scope="session")
def shield_cell(shield: ShieldKit) -> Any:
    return shield.cell


@pytest.fixture(scope="session")
def shield_filter(shield: ShieldKit) -> Any:
    return shield.filter


@pytest.fixture(scope="session")
def shield_monitor(shield: ShieldKit) -> Any:
    return shield.monitor
