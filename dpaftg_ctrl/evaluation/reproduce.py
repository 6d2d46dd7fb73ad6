"""``dpaftg reproduce``: the paper's whole pipeline in simulation, stage by stage, each timed.

1. collect: ``dpaftg collect`` -- the scripted expert's demonstrations on the training shapes (17 x 3 = 51);
2. train: ``dpaftg train`` for DPA-FTG, its four ablations (the ``ablation`` switches of dpaftg.yaml) and the
   four baselines (dp, dp_force, rdp, bc), each config written to OUT/configs/ first. Three ablations are
   made from the trained DPA-FTG by retraining their own part only (``--from runs/dpaftg --stage ...``):
   without fast-loop force and without weight transfer retrain pi_motion, without task selection drops the
   planner; each then shares the full method's other weights, so it differs from it in the ablated part
   alone. Without VQ changes the VQ-VAE that everything else is built on, so it trains every stage;
3. eval: ``dpaftg eval`` with configs/eval/paper.yaml pointed at OUT/runs/.

4. report: ``dpaftg report`` of the evaluation into OUT/report (docs/results/ form, with the stage times).

Every step runs as its own process; OUT/timings.json logs each attempt (command, wall time, exit status), and
a failed step stops the pipeline with its exit status. A restart with the same arguments resumes: a step that
finished before (OUT/stages.json: exit 0, the same command, the same bytes of its input files, its output
still there) is skipped; ``dpaftg collect --resume`` records only the demonstrations the store lacks, and
``dpaftg eval`` skips every trial with a result file, so a killed collect or evaluation goes on where it
stopped (a killed training step runs again from its start). ``fresh=True`` runs everything again.
``--quick`` trains one epoch per stage and evaluates with the protocol's quick section: a smoke run of the
whole path, not a result.
"""

from __future__ import annotations

import hashlib
import json
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, NamedTuple

import yaml

from dpaftg_ctrl.policy_registry import policy_names, policy_spec

__all__ = ["ABLATIONS", "BASELINES", "Step", "plan_commands", "reproduce"]


class Step(NamedTuple):
    stage: str
    label: str
    argv: list[str]
    inputs: tuple[Path, ...] = ()  # files whose bytes the step depends on (configs, the protocol)
    outputs: tuple[Path, ...] = ()  # what a finished step leaves; a step whose output is gone runs again
    always: bool = False  # run even when finished before (the report: cheap, and its inputs grow)

POLICY_DIR = Path("configs/policies")
PROTOCOL = Path("configs/eval/paper.yaml")
TRAIN_SHAPES = ("square", "circle", "octagon")
ABLATIONS = {"dpaftg_fixed_skill": {"fixed_skill": "most_used"}, "dpaftg_no_force": {"no_force": True},
             "dpaftg_no_vq": {"no_vq": True}, "dpaftg_no_transfer": {"no_transfer": True}}
# the ablations made from the trained DPA-FTG, with the stage each retrains (none: trained from scratch)
DERIVED_STAGE = {"dpaftg_fixed_skill": "planner", "dpaftg_no_force": "motion", "dpaftg_no_transfer": "motion"}
BASELINES = policy_names("baseline")
# the paper's table labels -> the run (a trained policy's name, or an ablation's)
ENTRY_RUNS = {**{policy_spec(n).label: n for n in ("dpaftg", *BASELINES)},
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


def plan_commands(out: Path, *, cell: str, demos_per_shape: int, quick: bool, jobs: int = 1,
                  fresh: bool = False) -> list[Step]:
    """Every step, in order."""
    dpaftg = [sys.executable, "-m", "dpaftg_ctrl"]
    demos = out / "demos.zarr"
    steps = [Step("collect", f"collect {demos_per_shape * len(TRAIN_SHAPES)} demos",
                  [*dpaftg, "collect", "--cell", cell, "--shapes", ",".join(TRAIN_SHAPES), "--episodes-per-shape",
                   str(demos_per_shape), "--out", str(demos), "--quiet", "--resume"], outputs=(demos,))]
    configs = write_configs(out, quick)
    full = out / "runs" / "dpaftg"
    for name, path in configs.items():
        run = out / "runs" / name
        argv = [*dpaftg, "train", "--config", str(path), "--data", str(demos), "--out", str(run), "--no-progress"]
        inputs: tuple[Path, ...] = (path,)
        if name in DERIVED_STAGE:  # after DPA-FTG (configs keep dpaftg first); again when DPA-FTG's weights change
            argv += ["--from", str(full), "--stage", DERIVED_STAGE[name]]
            inputs = (path, full / "model.safetensors")
        steps.append(Step("train", f"train {name}", argv, inputs=inputs, outputs=(run / "config.json",)))
    protocol = write_protocol(out)
    steps.append(Step("eval", "evaluate", [*dpaftg, "eval", "--cell", cell, "--protocol", str(protocol), "--out",
                                           str(out / "eval"), "--jobs", str(jobs), "--quiet",
                                           *(["--quick"] if quick else []), *(["--fresh"] if fresh else [])],
                      inputs=(protocol,), outputs=(out / "eval" / "results.json",)))
    steps.append(Step("report", "report", [*dpaftg, "report", "--eval", str(out / "eval"), "--out",
                                           str(out / "report"), "--timings", str(out / "timings.json")],
                      outputs=(out / "report" / "results.json",), always=True))
    return steps


def _digest(paths: tuple[Path, ...]) -> str:
    h = hashlib.sha256()
    for p in paths:
        h.update(str(p).encode())
        h.update(p.read_bytes() if p.is_file() else b"<missing>")
    return h.hexdigest()


def _finished(step: Step, state: dict[str, Any]) -> bool:
    rec = state.get(step.label)
    return (not step.always and isinstance(rec, dict) and rec.get("rc") == 0 and rec.get("argv") == step.argv
            and rec.get("inputs") == _digest(step.inputs) and all(p.exists() for p in step.outputs))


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
              stages: list[str] | None = None, jobs: int = 1, fresh: bool = False) -> int:
    from dpaftg_ctrl.evaluation.runner import write_json

    out.mkdir(parents=True, exist_ok=True)
    steps = [s for s in plan_commands(out, cell=cell, demos_per_shape=demos_per_shape, quick=quick, jobs=jobs,
                                      fresh=fresh)
             if not stages or s.stage in stages]
    timings_path, state_path = out / "timings.json", out / "stages.json"
    timings: list[dict[str, Any]] = json.loads(timings_path.read_text()) if timings_path.is_file() else []
    state: dict[str, Any] = {} if fresh or not state_path.is_file() else json.loads(state_path.read_text())
    checked = False
    for step in steps:
        stage, label, argv = step.stage, step.label, step.argv
        if stage == "train" and not checked and not dry_run:
            checked = True
            if not demos_have_cameras(out / "demos.zarr"):
                print("[train] WARNING: the demonstrations hold no camera streams; every policy is trained "
                      "without images (data.cameras: [])", flush=True)
                write_configs(out, quick, cameras=False)
                timings.append({"stage": "train", "step": "note", "note": "demonstrations without camera "
                                "streams: policies trained without images"})
        command = shlex.join(argv)
        if not dry_run and _finished(step, state):
            print(f"[{stage}] {label}: finished before ({state_path.name}), skipped", flush=True)
            continue
        print(f"[{stage}] {label}: {command}", flush=True)
        if dry_run:
            continue
        if stage == "collect" and fresh and (out / "demos.zarr").exists():
            shutil.rmtree(out / "demos.zarr")  # --resume would keep the old demonstrations
        if "--from" in argv:  # a derived run starts from a fresh copy of the one it is made from
            shutil.rmtree(Path(argv[argv.index("--out") + 1]), ignore_errors=True)
        start = time.monotonic()
        try:
            rc = subprocess.run(argv, check=False).returncode
        except KeyboardInterrupt:  # logged as an attempt (exit 130), then the pipeline stops
            timings.append({"stage": stage, "step": label, "minutes": round((time.monotonic() - start) / 60.0, 2),
                            "rc": 130, "quick": quick, "when": time.strftime("%Y-%m-%d %H:%M:%S"),
                            "command": command, "interrupted": True})
            write_json(timings_path, timings)
            raise
        minutes = (time.monotonic() - start) / 60.0
        timings.append({"stage": stage, "step": label, "minutes": round(minutes, 2), "rc": rc, "quick": quick,
                        "when": time.strftime("%Y-%m-%d %H:%M:%S"), "command": command})
        write_json(timings_path, timings)
        if rc == 0:
            state[label] = {"rc": 0, "argv": argv, "inputs": _digest(step.inputs), "minutes": round(minutes, 2),
                            "when": time.strftime("%Y-%m-%d %H:%M:%S")}
        else:
            state.pop(label, None)
        write_json(state_path, state)
        print(f"[{stage}] {label}: {minutes:.1f} min, exit {rc}", flush=True)
        if rc != 0:
            return rc
    return 0
