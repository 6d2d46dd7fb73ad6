"""``dpaftg reproduce``: the paper's whole pipeline in simulation, stage by stage, each timed.

1. collect: ``dpaftg collect --jobs N`` -- the scripted expert's demonstrations on the training shapes (17 x 3 =
   51), N episodes at a time;
2. train: ``dpaftg train`` for DPA-FTG, its four ablations (the ``ablation`` switches of dpaftg.yaml) and the
   four baselines (dp, dp_force, rdp, bc), each config written to OUT/configs/ first. Three ablations are
   made from the trained DPA-FTG by retraining their own part only (``--from runs/dpaftg --stage ...``):
   without fast-loop force and without weight transfer retrain pi_motion, without task selection drops the
   planner; each then shares the full method's other weights, so it differs from it in the ablated part
   alone. Without VQ changes the VQ-VAE that everything else is built on, so it trains every stage;
3. eval: ``dpaftg eval`` with configs/eval/paper.yaml pointed at OUT/runs/.

4. report: ``dpaftg report`` of the evaluation into OUT/report (docs/results/ form, with the stage times).

Every step runs as its own process, the trainings ``jobs`` at a time (each derived ablation once DPA-FTG has
finished; each with OMP_NUM_THREADS set to its share of the cores, its output in OUT/logs/). OUT/timings.json
logs each attempt (command, wall time, exit status), and after a failed step nothing new starts: the pipeline
stops with its exit status once the steps running beside it have finished. A restart with the same arguments
resumes: a step that finished before (OUT/stages.json: exit 0, the same command, the same bytes of its input
files, its output still there) is skipped; ``dpaftg collect --resume`` records only the demonstrations the
store lacks, and ``dpaftg eval`` skips every trial with a result file, so a killed collect or evaluation goes on
where it stopped (a killed training step runs again from its start). ``fresh=True`` runs everything again.
``--quick`` trains one epoch per stage and evaluates with the protocol's quick section: a smoke run of the
whole path, not a result.
"""

from __future__ import annotations

import hashlib
import json
import os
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
    after: tuple[str, ...] = ()  # labels of the steps it waits for; the train stage runs the others alongside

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
                   str(demos_per_shape), "--out", str(demos), "--quiet", "--resume", "--jobs", str(jobs)],
                  outputs=(demos,))]
    configs = write_configs(out, quick)
    full = out / "runs" / "dpaftg"
    for name, path in configs.items():
        run = out / "runs" / name
        argv = [*dpaftg, "train", "--config", str(path), "--data", str(demos), "--out", str(run), "--no-progress"]
        inputs: tuple[Path, ...] = (path,)
        if name in DERIVED_STAGE:  # after DPA-FTG (configs keep dpaftg first); again when DPA-FTG's weights change
            argv += ["--from", str(full), "--stage", DERIVED_STAGE[name]]
            inputs = (path, full / "model.safetensors")
        steps.append(Step("train", f"train {name}", argv, inputs=inputs, outputs=(run / "config.json",),
                          after=("train dpaftg",) if name in DERIVED_STAGE else ()))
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


def _env(stage: str, lanes: int) -> dict[str, str] | None:
    """A training that shares the cores with others gets its share of threads (torch would take them all
    in each process and the lanes would fight over them); the caller's own OMP_NUM_THREADS wins."""
    if stage != "train" or lanes == 1 or "OMP_NUM_THREADS" in os.environ:
        return None
    return {**os.environ, "OMP_NUM_THREADS": str(max(1, (os.cpu_count() or 1) // lanes))}


class _Pipeline:
    """Runs the steps, logging each attempt to OUT/timings.json and each success to OUT/stages.json."""

    def __init__(self, out: Path, *, quick: bool, fresh: bool) -> None:
        self.out, self.quick, self.fresh = out, quick, fresh
        self.timings_path, self.state_path = out / "timings.json", out / "stages.json"
        self.timings: list[dict[str, Any]] = (json.loads(self.timings_path.read_text())
                                              if self.timings_path.is_file() else [])
        self.state: dict[str, Any] = ({} if fresh or not self.state_path.is_file()
                                      else json.loads(self.state_path.read_text()))

    def _launch(self, step: Step, lanes: int) -> tuple[subprocess.Popen, float, Any]:
        argv = step.argv
        if step.stage == "collect" and self.fresh and (self.out / "demos.zarr").exists():
            shutil.rmtree(self.out / "demos.zarr")  # --resume would keep the old demonstrations
        if "--from" in argv:  # a derived run starts from a fresh copy of the one it is made from
            shutil.rmtree(Path(argv[argv.index("--out") + 1]), ignore_errors=True)
        log = None
        if lanes > 1:  # several at once: each to its own log, the console keeps one line per start and end
            (self.out / "logs").mkdir(exist_ok=True)
            log = (self.out / "logs" / f"{step.label.replace(' ', '_')}.log").open("w")
        proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT if log else None,
                                env=_env(step.stage, lanes))
        return proc, time.monotonic(), log

    def _record(self, step: Step, rc: int, start: float, **extra: Any) -> float:
        from dpaftg_ctrl.evaluation.runner import write_json

        minutes = (time.monotonic() - start) / 60.0
        self.timings.append({"stage": step.stage, "step": step.label, "minutes": round(minutes, 2), "rc": rc,
                             "quick": self.quick, "when": time.strftime("%Y-%m-%d %H:%M:%S"),
                             "command": shlex.join(step.argv), **extra})
        write_json(self.timings_path, self.timings)
        if rc == 0:
            self.state[step.label] = {"rc": 0, "argv": step.argv, "inputs": _digest(step.inputs),
                                      "minutes": round(minutes, 2), "when": time.strftime("%Y-%m-%d %H:%M:%S")}
        else:
            self.state.pop(step.label, None)
        write_json(self.state_path, self.state)
        return minutes

    def run(self, steps: list[Step], lanes: int) -> int:
        """Up to ``lanes`` steps at once, each once the steps it names in ``after`` have finished; after a
        failure nothing new starts, the running ones finish, and the first failure's exit status is returned."""
        labels = {s.label for s in steps}
        ok = {label for s in steps for label in s.after if label not in labels}  # filtered out: not waited for
        pending, running, failed = list(steps), {}, 0
        while pending or running:
            while not failed and len(running) < lanes:
                step = next((s for s in pending if all(a in ok for a in s.after)), None)
                if step is None:
                    break
                pending.remove(step)
                if _finished(step, self.state):
                    print(f"[{step.stage}] {step.label}: finished before ({self.state_path.name}), skipped",
                          flush=True)
                    ok.add(step.label)
                    continue
                print(f"[{step.stage}] {step.label}: {shlex.join(step.argv)}", flush=True)
                proc, start, log = self._launch(step, lanes)
                running[proc] = (step, start, log)
            if not running:
                break  # what is left waits on a step that failed
            try:
                done = self._wait(list(running))
            except KeyboardInterrupt:  # every running step logged as an interrupted attempt, then stop
                for proc, (step, start, _log) in running.items():
                    proc.terminate()
                    proc.wait()
                    self._record(step, 130, start, interrupted=True)
                raise
            for proc in done:
                step, start, log = running.pop(proc)
                if log is not None:
                    log.close()
                rc = proc.returncode
                minutes = self._record(step, rc, start)
                print(f"[{step.stage}] {step.label}: {minutes:.1f} min, exit {rc}", flush=True)
                if rc == 0:
                    ok.add(step.label)
                elif not failed:
                    failed = rc
        return failed

    @staticmethod
    def _wait(procs: list[subprocess.Popen]) -> list[subprocess.Popen]:
        if len(procs) == 1:
            procs[0].wait()
            return procs
        while True:
            done = [p for p in procs if p.poll() is not None]
            if done:
                return done
            time.sleep(0.5)


def reproduce(out: Path, *, cell: str, demos_per_shape: int = 17, dry_run: bool = False, quick: bool = False,
              stages: list[str] | None = None, jobs: int = 1, fresh: bool = False) -> int:
    """The pipeline; ``jobs`` processes at once in the train stage (its trainings, each with its share of the
    cores) and in the eval stage (trial workers); the other stages run one step at a time."""
    out.mkdir(parents=True, exist_ok=True)
    steps = [s for s in plan_commands(out, cell=cell, demos_per_shape=demos_per_shape, quick=quick, jobs=jobs,
                                      fresh=fresh)
             if not stages or s.stage in stages]
    if dry_run:
        for step in steps:
            print(f"[{step.stage}] {step.label}: {shlex.join(step.argv)}"
                  + (f"  (after {', '.join(step.after)})" if step.after else ""), flush=True)
        return 0
    pipeline = _Pipeline(out, quick=quick, fresh=fresh)
    for stage in dict.fromkeys(s.stage for s in steps):  # in order, each stage done before the next
        if stage == "train" and not demos_have_cameras(out / "demos.zarr"):
            print("[train] WARNING: the demonstrations hold no camera streams; every policy is trained "
                  "without images (data.cameras: [])", flush=True)
            write_configs(out, quick, cameras=False)
            pipeline.timings.append({"stage": "train", "step": "note", "note": "demonstrations without camera "
                                     "streams: policies trained without images"})
        rc = pipeline.run([s for s in steps if s.stage == stage], jobs if stage == "train" else 1)
        if rc != 0:
            return rc
    return 0
