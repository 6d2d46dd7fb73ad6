"""``dpaftg reproduce`` resumes: a restart with the same arguments skips the steps that finished (same
command, same input bytes, output still there) and runs the rest; ``dpaftg collect --resume`` records only
the demonstrations a store lacks. The pipeline's steps are replaced by tiny commands here (the real steps
take hours); the trial-level resume of the evaluation is in test_eval_cli.py."""

from __future__ import annotations

import json
import sys

from dpaftg_ctrl.evaluation import reproduce as repro
from dpaftg_ctrl.evaluation.reproduce import Step


def _tally(path, tag):
    """A step that appends its tag to a log file (to count how often it ran)."""
    return [sys.executable, "-c", f"open({str(path)!r}, 'a').write({tag!r} + '\\n')"]


def fake_plan(tmp_path):
    log, gate, cfg = tmp_path / "log.txt", tmp_path / "gate", tmp_path / "config.yaml"

    def plan(out, **_):
        return [
            Step("collect", "collect", _tally(log, "collect"), outputs=(log,)),
            Step("eval", "train-ish", [sys.executable, "-c",
                                       f"import os, sys; open({str(log)!r}, 'a').write('second\\n'); "
                                       f"sys.exit(0 if os.path.exists({str(gate)!r}) else 3)"], inputs=(cfg,)),
            Step("report", "report", _tally(log, "report"), always=True),
        ]
    return plan, log, gate, cfg


def test_a_restart_skips_finished_steps_and_reruns_the_failed_one(tmp_path, monkeypatch):
    plan, log, gate, cfg = fake_plan(tmp_path)
    cfg.write_text("a: 1\n")
    monkeypatch.setattr(repro, "plan_commands", plan)
    out = tmp_path / "out"
    assert repro.reproduce(out, cell="c") == 3  # the second step fails: the pipeline stops there
    assert log.read_text().split() == ["collect", "second"]
    state = json.loads((out / "stages.json").read_text())
    assert list(state) == ["collect"] and state["collect"]["rc"] == 0
    gate.touch()
    assert repro.reproduce(out, cell="c") == 0  # restart: collect is skipped
    assert log.read_text().split() == ["collect", "second", "second", "report"]
    timings = json.loads((out / "timings.json").read_text())
    assert [(t["step"], t["rc"]) for t in timings] == [("collect", 0), ("train-ish", 3), ("train-ish", 0),
                                                        ("report", 0)]
    assert all(t["command"].startswith(sys.executable) for t in timings)
    assert repro.reproduce(out, cell="c") == 0  # everything finished: only the report runs again
    assert log.read_text().split()[4:] == ["report"]
    cfg.write_text("a: 2\n")  # an input changed: that step runs again
    assert repro.reproduce(out, cell="c") == 0
    assert log.read_text().split()[5:] == ["second", "report"]
    assert repro.reproduce(out, cell="c", fresh=True) == 0  # --fresh: everything again
    assert log.read_text().split()[7:] == ["collect", "second", "report"]


def test_the_real_plan_resumes_each_stage_its_own_way(tmp_path):
    steps = repro.plan_commands(tmp_path, cell="configs/cells/sim_pair.yaml", demos_per_shape=1, quick=True,
                                jobs=2)
    by = {s.label: s for s in steps}
    assert "--resume" in by["collect 3 demos"].argv
    ev = by["evaluate"].argv
    assert ev[ev.index("--jobs") + 1] == "2" and "--fresh" not in ev
    assert by["train dpaftg"].inputs == (tmp_path / "configs" / "dpaftg.yaml",)
    assert by["train dpaftg"].outputs == (tmp_path / "runs" / "dpaftg" / "config.json",)
    assert by["report"].always and "--timings" in by["report"].argv
    labels = list(by)
    full = tmp_path / "runs" / "dpaftg"
    for name, stage in (("fixed_skill", "planner"), ("no_force", "motion"), ("no_transfer", "motion")):
        step = by[f"train dpaftg_{name}"]  # made from the full method, after it; again when its weights change
        assert step.argv[step.argv.index("--from") + 1] == str(full) and step.argv[-2:] == ["--stage", stage]
        assert full / "model.safetensors" in step.inputs
        assert labels.index(f"train dpaftg_{name}") > labels.index("train dpaftg")
    assert "--from" not in by["train dpaftg_no_vq"].argv  # a new VQ-VAE: every stage trains
    fresh = {s.label: s for s in repro.plan_commands(tmp_path, cell="c", demos_per_shape=1, quick=True,
                                                     fresh=True)}
    assert "--fresh" in fresh["evaluate"].argv


def test_collect_resume_records_only_the_missing_demonstrations(tmp_path, capsys):
    from dpaftg_ctrl.cli import main
    from dpaftg_ctrl.recording import EpisodeStore

    args = ["collect", "--shapes", "square", "--episodes-per-shape", "1", "--max-duration", "0.3", "--out",
            str(tmp_path / "d.zarr"), "--quiet", "--option", "cameras=false"]
    assert main(args) == 0
    assert main([*args[:4], "2", *args[5:], "--resume"]) == 0
    assert "1 demonstrations" in capsys.readouterr().out.splitlines()[-1]
    store = EpisodeStore(tmp_path / "d.zarr", mode="r")
    assert sorted(ep.attrs["seed"] for ep in store) == [0, 1]
