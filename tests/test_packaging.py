"""The installed layout: every part imports by its namespaced name after `pip install .` and `-e .`."""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NAMES = ["dpaftg_ctrl", "dpaftg_ctrl.drivers", "dpaftg_ctrl.safety", "dpaftg_ctrl.policies"]
DIRS = {"dpaftg_ctrl": "dpaftg_ctrl", "dpaftg_ctrl.drivers": "drivers", "dpaftg_ctrl.safety": "safety",
        "dpaftg_ctrl.policies": "policies"}
PROBE = ("import importlib, json, sys; out = {}\n"
         "for n in sys.argv[1:]:\n    out[n] = importlib.import_module(n).__file__\n"
         "import dpaftg_ctrl.robot_model as rm; out['urdf'] = str(rm.urdf_path())\n"
         "print(json.dumps(out))")


def _package_dirs() -> set[str]:
    found = set()
    for top, name in DIRS.items():
        base = ROOT / name
        for init in base.rglob("__init__.py"):
            rel = init.parent.relative_to(base)
            found.add(".".join([top, *rel.parts]) if rel.parts else top)
    return found


def test_pyproject_lists_every_package():
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())
    listed = set(cfg["tool"]["setuptools"]["packages"])
    assert listed == _package_dirs(), "pyproject.toml [tool.setuptools] packages is out of date"


def _probe(python: str, env: dict[str, str], cwd: Path) -> dict[str, str]:
    import json

    out = subprocess.run([python, "-c", PROBE, *NAMES, "dpaftg_ctrl.drivers.sim.config"], cwd=cwd, env=env,
                         capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def _env(extra_path: str | None = None) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    if extra_path:
        env["PYTHONPATH"] = extra_path
    return env


@pytest.mark.slow
def test_regular_install_imports_namespaced_parts(tmp_path):
    wheel_dir = tmp_path / "wheel"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w",
                    str(wheel_dir), str(ROOT)], check=True, capture_output=True)
    wheel = next(wheel_dir.glob("dpaftg-*.whl"))
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target),
                    str(wheel)], check=True, capture_output=True)
    deps = sysconfig.get_paths()["purelib"]
    files = _probe(sys.executable, _env(f"{target}{os.pathsep}{deps}"), tmp_path)
    for name in NAMES:
        assert Path(files[name]).is_relative_to(target), (name, files[name])
    assert Path(files["urdf"]).is_file()


@pytest.mark.slow
def test_editable_install_imports_namespaced_parts(tmp_path):
    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=False)
    python = str(env_dir / "bin" / "python")
    # the dependencies of this environment, including paths that its .pth files add (pin's cmeel prefix)
    deps = os.pathsep.join(p for p in sys.path if p.startswith(sys.prefix) and Path(p).is_dir())
    # pip from this interpreter installs into the fresh venv (its --python option picks the target)
    subprocess.run([sys.executable, "-m", "pip", "--python", python, "install", "-q", "--no-deps",
                    "--no-build-isolation", "-e", str(ROOT)], check=True, capture_output=True,
                   env=_env(deps))
    files = _probe(python, _env(deps), tmp_path)
    for name in NAMES:
        expected = ROOT / DIRS[name] / "__init__.py"
        assert Path(files[name]) == expected, (name, files[name])
    assert Path(files["urdf"]).is_file()
