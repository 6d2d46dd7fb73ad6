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


def _py(code):
    return [sys.executable, "-c", code]


def test_trainings_run_side_by_side_and_a_derived_one_waits_for_its_source(tmp_path, monkeypatch):
    d = tmp_path
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    full = _py(  # finishes only once the independent training has started beside it
        f"import os, time\nfor _ in range(600):\n    if os.path.exists({str(d / 'c.started')!r}): break\n"
        f"    time.sleep(0.05)\nelse: raise SystemExit(5)\n"
        f"open({str(d / 'full.done')!r}, 'w').write(os.environ.get('OMP_NUM_THREADS', ''))")
    derived = _py(f"import os, sys; sys.exit(0 if os.path.exists({str(d / 'full.done')!r}) else 4)")
    other = _py(f"open({str(d / 'c.started')!r}, 'w'); print('training c')")
    steps = [Step("train", "train full", full), Step("train", "train derived", derived, after=("train full",)),
             Step("train", "train other", other), Step("report", "report", _tally(d / "log.txt", "report"))]
    monkeypatch.setattr(repro, "plan_commands", lambda out, **_: steps)
    monkeypatch.setattr(repro, "demos_have_cameras", lambda demos: True)
    out = d / "out"
    assert repro.reproduce(out, cell="c", jobs=2) == 0
    timings = json.loads((out / "timings.json").read_text())
    assert {t["step"]: t["rc"] for t in timings} == {"train full": 0, "train other": 0, "train derived": 0,
                                                     "report": 0}
    assert [t["step"] for t in timings][-1] == "report"  # the next stage after the whole train stage
    assert (d / "full.done").read_text() == str(max(1, (repro.os.cpu_count() or 1) // 2))  # its share
    assert (out / "logs" / "train_other.log").read_text().strip() == "training c"  # each its own log


def test_after_a_failed_training_nothing_new_starts_and_its_dependants_never_run(tmp_path, monkeypatch):
    d = tmp_path
    steps = [Step("train", "train full", _py("raise SystemExit(7)")),
             Step("train", "train derived", _tally(d / "log.txt", "derived"), after=("train full",)),
             Step("train", "train other", _tally(d / "log.txt", "other")),
             Step("eval", "evaluate", _tally(d / "log.txt", "eval"))]
    monkeypatch.setattr(repro, "plan_commands", lambda out, **_: steps)
    monkeypatch.setattr(repro, "demos_have_cameras", lambda demos: True)
    assert repro.reproduce(d / "out", cell="c", jobs=2) == 7
    assert (d / "log.txt").read_text().split() == ["other"]  # started beside it; no eval, no derived
    state = json.loads((d / "out" / "stages.json").read_text())
    assert set(state) == {"train other"}
    # the restart runs only what did not finish; the derived one waits for its source again
    steps[0] = Step("train", "train full", _py("pass"))
    assert repro.reproduce(d / "out", cell="c", jobs=2) == 0
    assert (d / "log.txt").read_text().split() == ["other", "derived", "eval"]


def test_the_real_plan_resumes_each_stage_its_own_way(tmp_path):
    steps = repro.plan_commands(tmp_path, cell="configs/cells/sim_pair.yaml", demos_per_shape=1, quick=True,
                                jobs=2)
    by = {s.label: s for s in steps}
    assert "--resume" in by["collect 3 demos"].argv
    col = by["collect 3 demos"].argv
    assert col[col.index("--jobs") + 1] == "2"  # episodes recorded two at a time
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
        assert step.after == ("train dpaftg",)
    assert "--from" not in by["train dpaftg_no_vq"].argv  # a new VQ-VAE: every stage trains
    assert by["train dpaftg_no_vq"].after == by["train rdp"].after == ()  # alongside DPA-FTG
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


def test_collect_refuses_a_bad_cell_option_or_shape_before_its_store_exists(tmp_path, capsys):
    from dpaftg_ctrl.cli import main

    base = ["collect", "--episodes-per-shape", "1", "--max-duration", "0.3", "--quiet"]
    for i, extra in enumerate((["--cell", str(tmp_path / "missing.yaml"), "--shapes", "square"],
                               ["--shapes", "square", "--option", "standoff=-1"],
                               ["--shapes", "square,heptadecagon"])):
        out = tmp_path / f"d{i}.zarr"
        assert main([*base, *extra, "--out", str(out)]) == 2, extra
        assert not out.exists(), extra  # nothing written, not even an empty store
    err = capsys.readouterr().err
    assert "missing.yaml" in err and "standoff" in err and "heptadecagon" in err
