"""pyproject.toml tells the truth about what the code needs.

- The floors: the episode store uses the zarr 3 API, so the zarr floor is 3 and the Python floor is at least
  the one zarr itself declares (3.11). This is the mismatch that made `pip install` on Python 3.10 pick zarr
  2.18 and recording fail.
- Every third-party package the code imports is declared, in the core or in the extra of the part that
  imports it; the core imports only core packages at module level.
- The core really works without the extras: with their packages made unimportable, the command line and
  the core modules still import.
"""

from __future__ import annotations

import ast
import functools
import importlib.metadata as md
import re
import subprocess
import sys
import tomllib
from collections.abc import Mapping
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
PROJECT = PYPROJECT["project"]
DIRS = {"dpaftg_ctrl": "dpaftg_ctrl", "drivers": "dpaftg_ctrl.drivers", "safety": "dpaftg_ctrl.safety",
        "policies": "dpaftg_ctrl.policies"}

# Which extra a module (by its dotted-name prefix) may need beyond the core; the longest prefix wins.
PART_EXTRA = {
    "dpaftg_ctrl.safety": "control",
    "dpaftg_ctrl.safety.testing": "shield-testing",
    "dpaftg_ctrl.drivers.can_gripper": "control",
    "dpaftg_ctrl.drivers.realsense": "realsense",
    "dpaftg_ctrl.drivers.sim": "sim",
    "dpaftg_ctrl.policies": "learning",
    "dpaftg_ctrl.interop.lerobot": "lerobot",
    "dpaftg_ctrl.envs": "gymnasium",
    "dpaftg_ctrl.runtime.rerun_view": "rerun",
}
# zarr 3-only API (absent from zarr 2) that the code relies on
ZARR3_API = ("create_array(", ".members(")


def _name(req: str) -> str:
    return re.split(r"[<>=!~;\[ ]", req, maxsplit=1)[0].strip().lower().replace("_", "-")


def _floor(req: str) -> tuple[int, ...] | None:
    m = re.search(r">=\s*([0-9][0-9.]*)", req)
    return tuple(int(x) for x in m.group(1).split(".") if x) if m else None


def _extras() -> dict[str, set[str]]:
    out: dict[str, set[str]] = {}
    for extra, reqs in PROJECT["optional-dependencies"].items():
        names: set[str] = set()
        for r in reqs:
            if _name(r) == "dpaftg":  # self-reference: dpaftg[a,b]
                inner = re.search(r"\[(.*)\]", r)
                assert inner, r
                names |= {f"@{e.strip()}" for e in inner.group(1).split(",")}
            else:
                names.add(_name(r))
        out[extra] = names
    # resolve self-references
    def resolve(extra: str) -> set[str]:
        res: set[str] = set()
        for n in out[extra]:
            res |= resolve(n[1:]) if n.startswith("@") else {n}
        return res

    return {e: resolve(e) for e in out}


CORE = {_name(r) for r in PROJECT["dependencies"]}
EXTRAS = _extras()


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT)
    top = DIRS[rel.parts[0]]
    parts = list(rel.with_suffix("").parts[1:])
    if parts and parts[-1] == "__init__":
        parts.pop()
    return ".".join([top, *parts])


def _imports(path: Path) -> tuple[set[str], set[str]]:
    """Top-level names of third-party modules imported at module level and inside functions."""
    tree = ast.parse(path.read_text())
    top: set[str] = set()
    lazy: set[str] = set()

    def names(node: ast.AST) -> list[str]:
        if isinstance(node, ast.Import):
            return [a.name.split(".")[0] for a in node.names]
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            return [node.module.split(".")[0]]
        return []

    for node in tree.body:
        if isinstance(node, ast.If | ast.Try):  # TYPE_CHECKING blocks, optional imports
            for sub in ast.walk(node):
                lazy.update(names(sub))
            continue
        top.update(names(node))
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            for sub in ast.walk(node):
                lazy.update(names(sub))
    skip = set(sys.stdlib_module_names) | {"dpaftg_ctrl", "__future__"}
    return top - skip, (lazy - top) - skip


def _sources() -> list[Path]:
    return sorted(p for d in DIRS for p in (ROOT / d).rglob("*.py"))


# import names whose distribution the installed metadata does not reveal (cmeel layout) or that may be absent
KNOWN_DISTS = {"pinocchio": ["pin"], "pyrealsense2": ["pyrealsense2"]}


@functools.cache
def _packages_distributions() -> Mapping[str, list[str]]:
    return md.packages_distributions()


def _dist_of(module: str) -> set[str]:
    dists = _packages_distributions().get(module) or KNOWN_DISTS.get(module, [])
    return {d.lower().replace("_", "-") for d in dists}


def _extra_of(module_name: str) -> str | None:
    best = None
    for prefix, extra in PART_EXTRA.items():
        if (module_name == prefix or module_name.startswith(prefix + ".")) and (
                best is None or len(prefix) > len(best[0])):
            best = (prefix, extra)
    return best[1] if best else None


def test_python_floor_covers_the_zarr_api_used():
    uses_zarr3 = [str(p.relative_to(ROOT)) for p in _sources()
                  if "zarr" in p.read_text() and any(api in p.read_text() for api in ZARR3_API)]
    assert uses_zarr3, "expected the episode store to use the zarr 3 API"
    zarr_req = next(r for r in PROJECT["dependencies"] if _name(r) == "zarr")
    assert (_floor(zarr_req) or (0,)) >= (3,), f"{uses_zarr3} use the zarr 3 API but pyproject says {zarr_req!r}"
    py_floor = _floor(PROJECT["requires-python"])
    # zarr 3.0's own floor is Python 3.11; the installed zarr says which floor it needs too
    zarr_py = _floor(md.metadata("zarr").get("Requires-Python") or ">=3.11")
    assert py_floor is not None and py_floor >= max((3, 11), zarr_py or (0,)), (
        f"requires-python {PROJECT['requires-python']!r} admits Pythons that zarr >= 3 does not support")
    assert PYPROJECT["tool"]["ruff"]["target-version"] == "py" + "".join(map(str, py_floor[:2]))


def test_license_is_an_spdx_string():
    assert isinstance(PROJECT["license"], str), "setuptools deprecates license = {text = ...}; use an SPDX string"
    setuptools_req = next(r for r in PYPROJECT["build-system"]["requires"] if _name(r) == "setuptools")
    assert (_floor(setuptools_req) or (0,)) >= (77,), "an SPDX license string needs setuptools >= 77 (PEP 639)"


def test_every_imported_package_is_declared_where_it_is_needed():
    declared_anywhere = CORE | set().union(*EXTRAS.values())
    problems = []
    for path in _sources():
        name = _module_name(path)
        extra = _extra_of(name)
        allowed_top = CORE | (EXTRAS.get(extra, set()) if extra else set())
        top, lazy = _imports(path)
        for mod in sorted(top | lazy):
            dists = _dist_of(mod)
            if not dists:
                problems.append(f"{name}: imports '{mod}', which no installed distribution provides")
                continue
            if not dists & declared_anywhere:
                problems.append(f"{name}: imports '{mod}' ({sorted(dists)}) declared in no dependency or extra")
            elif mod in top and not dists & allowed_top:
                where = f"the '{extra}' extra" if extra else "the core"
                problems.append(f"{name}: imports '{mod}' at module level, but {sorted(dists)} is not in {where}")
    assert not problems, "\n".join(problems)


def test_all_extra_is_what_the_makefile_installs():
    makefile = (ROOT / "Makefile").read_text()
    assert '".[all,dev,realsense]"' in makefile
    assert EXTRAS["all"] >= (EXTRAS["control"] | EXTRAS["learning"] | EXTRAS["sim"] | EXTRAS["lerobot"]
                             | EXTRAS["gymnasium"] | EXTRAS["tensorboard"] | EXTRAS["rerun"])


BLOCKER = """
import importlib.abc, sys
BLOCKED = set(sys.argv[1].split(","))
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"blocked: {name}")
        return None
sys.meta_path.insert(0, Block())
import importlib
for m in sys.argv[2].split(","):
    importlib.import_module(m)
from dpaftg_ctrl.cli import build_parser
build_parser().format_help()
print("ok")
"""

# the importable names of every extra's packages (not the core's)
EXTRA_MODULES = ["torch", "safetensors", "tqdm", "pybullet", "matplotlib", "PIL", "osqp", "scipy", "qpsolvers",
                 "daqp", "quadprog", "can", "pyarrow", "av", "pyrealsense2", "gymnasium", "rerun",
                 "tensorboard"]
CORE_MODULES = ["dpaftg_ctrl", "dpaftg_ctrl.config", "dpaftg_ctrl.registry", "dpaftg_ctrl.recording",
                "dpaftg_ctrl.robot_model", "dpaftg_ctrl.cell", "dpaftg_ctrl.runtime.lockstep",
                "dpaftg_ctrl.bus.session", "dpaftg_ctrl.interop.lerobot"]


CONTROL_MODULES = ["osqp", "scipy", "qpsolvers", "daqp", "quadprog", "can"]
LEARNING_MODULES = ["torch", "safetensors", "tqdm"]
SIM_MODULES = ["pybullet", "matplotlib", "PIL"]
NODES = {
    # the core alone: the command line, config checking, recording, the bus
    "core": (EXTRA_MODULES, CORE_MODULES),
    # a control-only node ("control" extra): shield, real drivers, the 60 Hz loop; no torch, no PyBullet
    "control": ([m for m in EXTRA_MODULES if m not in CONTROL_MODULES],
                [*CORE_MODULES, "dpaftg_ctrl.safety.filter", "dpaftg_ctrl.safety.backends",
                 "dpaftg_ctrl.bus.control", "dpaftg_ctrl.drivers.fri", "dpaftg_ctrl.drivers.ati.sensor",
                 "dpaftg_ctrl.drivers.can_gripper.gripper", "dpaftg_ctrl.policies.expert"]),
    # a planner-only node ("learning" extra): the diffusion planner over the bus; no QP solvers, no PyBullet
    "learning": ([m for m in EXTRA_MODULES if m not in LEARNING_MODULES],
                 [*CORE_MODULES, "dpaftg_ctrl.bus.nodes", "dpaftg_ctrl.policies.dpaftg",
                  "dpaftg_ctrl.policies.planner", "dpaftg_ctrl.policies.checkpoint"]),
}


@pytest.mark.parametrize("node", list(NODES))
def test_a_node_imports_with_only_its_extra(node):
    blocked, modules = NODES[node]
    out = subprocess.run([sys.executable, "-c", BLOCKER, ",".join(blocked), ",".join(modules)],
                         capture_output=True, text=True, check=False, cwd=ROOT)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-3000:]


@pytest.mark.parametrize("extra", ["control", "learning", "sim", "lerobot", "gymnasium", "tensorboard", "rerun"])
def test_each_extra_is_installed_here(extra):
    """`make test` installs `all`: every extra's packages are present, so their tests run rather than skip."""
    missing = []
    for req in PROJECT["optional-dependencies"][extra]:
        try:
            md.version(_name(req))
        except md.PackageNotFoundError:
            missing.append(req)
    assert not missing, f"extra '{extra}': not installed: {missing} (pip install -e '.[{extra}]')"
