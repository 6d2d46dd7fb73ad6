"""``dpaftg reproduce``: the paper's whole pipeline in simulation, stage by stage, each timed.

1. collect: ``dpaftg collect`` -- the scripted expert's demonstrations on the training shapes (17 x 3 = 51);
2. train: ``dpaftg train`` for DPA-FTG, its four ablations (the ``ablation`` switches of dpaftg.yaml) and the
   four baselines (dp, dp_force, rdp, bc), each config written to OUT/configs/ first;
3. eval: ``dpaftg eval`` with configs/eval/paper.yaml pointed at OUT/runs/.

Every stage runs as its own process; OUT/timings.json holds the wall time of each (rewritten after each), and
a failed stage stops the pipeline with its exit status. ``--quick`` trains one epoch per stage and evaluates
with the protocol's quick section: a smoke run of the whole path, not a result.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import yaml

__all__ = ["ABLATIONS", "BASELINES", "plan_commands", "reproduce"]

POLICY_DIR = Path("configs/policies")
PROTOCOL = Path("configs/eval/paper.yaml")
TRAIN_SHAPES = ("square", "circle", "octagon")
ABLATIONS = {"dpaftg_fixed_skill": {"fixed_skill": "most_used"}, "dpaftg_no_force": {"no_force": True},
             "dpaftg_no_vq": {"no_vq": True}, "dpaftg_no_transfer": {"no_transfer": True}}
BASELINES = ("dp", "dp_force", "rdp", "bc")
ENTRY_RUNS = {"DPA-FTG": "dpaftg", "RDP": "rdp", "DP w/ Force": "dp_force", "DP-Vanilla": "dp", "BC": "bc",
              "w/o Task Selection": "dpaftg_fixed_skill", "w/o Fast-Loop Force": "dpaftg_no_force",
              "w/o VQ Quantization": "dpaftg_no_vq", "w/o Weight Transfer": "dpaftg_no_transfer"}


def _one_epoch(node: Any) -> Any:
    """Every ``train`` section of a policy config set to one epoch (the quick smoke run)."""
    if isinstance(node, dict):
        return {k: ({**v, "epochs": 1} if k == "train" and isinstance(v, dict) else _one_epoch(v))
                for k, v in node.items()}
    return node


def write_configs(out: Path, quick: bool, cameras: bool = True) -> dict[str, Path]:
    """The training configs of every run: the repository's YAMLs, the ablations derived from dpaftg.yaml.

    ``cameras=False`` (demonstrations recorded without camera streams) trains every policy without images."""
    cfg_dir = out / "configs"
    cfg_dir.mkdir(parents=True, exist_ok=True)
    base = yaml.safe_load((POLICY_DIR / "dpaftg.yaml").read_text())
    docs: dict[str, Any] = {"dpaftg": base}
    for name, switch in ABLATIONS.items():
        docs[name] = {**base, "ablation": {**base.get("ablation", {}), **switch}}
    for name in BASELINES:
        docs[name] = yaml.safe_load((POLICY_DIR / f"{name}.yaml").read_text())
    paths = {}
    for name, base_doc in docs.items():
        doc = base_doc if cameras else {**base_doc, "data": {**base_doc.get("data", {}), "cameras": []}}
        paths[name] = cfg_dir / f"{name}.yaml"
        paths[name].write_text(yaml.safe_dump(_one_epoch(doc) if quick else doc, sort_keys=False))
    return paths


def write_protocol(out: Path) -> Path:
    doc = yaml.safe_load(PROTOCOL.read_text())
    for group in ("methods", "ablations"):
        doc[group] = {name: str(out / "runs" / ENTRY_RUNS.get(name, name)) for name in doc.get(group, {})}
    path = out / "protocol.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def plan_commands(out: Path, *, cell: str, demos_per_shape: int, quick: bool) -> list[tuple[str, str, list[str]]]:
    """(stage, label, argv) of every step, in order."""
    dpaftg = [sys.executable, "-m", "dpaftg_ctrl"]
    demos = out / "demos.zarr"
    steps: list[tuple[str, str, list[str]]] = [
        ("collect", f"collect {demos_per_shape * len(TRAIN_SHAPES)} demos",
         [*dpaftg, "collect", "--cell", cell, "--shapes", ",".join(TRAIN_SHAPES), "--episodes-per-shape",
          str(demos_per_shape), "--out", str(demos), "--quiet"])]
    configs = write_configs(out, quick)
    for name, path in configs.items():
        steps.append(("train", f"train {name}", [*dpaftg, "train", "--config", str(path), "--data", str(demos),
                                                 "--out", str(out / "runs" / name), "--no-progress"]))
    protocol = write_protocol(out)
    steps.append(("eval", "evaluate", [*dpaftg, "eval", "--cell", cell, "--protocol", str(protocol), "--out",
                                       str(out / "eval"), *(["--quick"] if quick else [])]))
    return steps


def demos_have_cameras(demos: Path) -> bool:
    """Whether the first complete demonstration holds a camera stream for every camera its attrs name."""
    from dpaftg_ctrl.recording import EpisodeStore

    store = EpisodeStore(demos, mode="r")
    names = store.episodes()
    if not names:
        raise ValueError(f"no complete demonstrations in {demos}")
    ep = store.read(names[0])
    cams = ep.attrs.get("camera_order") or []
    return bool(cams) and all(f"camera/{c}" in ep.streams for c in cams)


def reproduce(out: Path, *, cell: str, demos_per_shape: int = 17, dry_run: bool = False, quick: bool = False,
              stages: list[str] | None = None) -> int:
    out.mkdir(parents=True, exist_ok=True)
    steps = [s for s in plan_commands(out, cell=cell, demos_per_shape=demos_per_shape, quick=quick)
             if not stages or s[0] in stages]
    timings_path = out / "timings.json"
    timings: list[dict[str, Any]] = json.loads(timings_path.read_text()) if timings_path.is_file() else []
    checked = False
    for stage, label, argv in steps:
        if stage == "train" and not checked and not dry_run:
            checked = True
            if not demos_have_cameras(out / "demos.zarr"):
                print("[train] WARNING: the demonstrations hold no camera streams; every policy is trained "
                      "without images (data.cameras: [])", flush=True)
                write_configs(out, quick, cameras=False)
                timings.append({"stage": "train", "step": "note", "note": "demonstrations without camera "
                                "streams: policies trained without images"})
        print(f"[{stage}] {label}: {' '.join(argv)}", flush=True)
        if dry_run:
            continue
        start = time.monotonic()
        rc = subprocess.run(argv, check=False).returncode
        minutes = (time.monotonic() - start) / 60.0
        timings.append({"stage": stage, "step": label, "minutes": round(minutes, 2), "rc": rc, "quick": quick,
                        "when": time.strftime("%Y-%m-%d %H:%M:%S")})
        timings_path.write_text(json.dumps(timings, indent=1))
        print(f"[{stage}] {label}: {minutes:.1f} min, exit {rc}", flush=True)
        if rc != 0:
            return rc
    return 0
