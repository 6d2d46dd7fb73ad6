"""``dpaftg eval --quick`` end to end with the scripted expert in the simulated cell (a few simulated seconds
per trial): the report's files (results.json in the issue's form, trials.json, one file per trial), resume
and tables-only re-aggregation, ``dpaftg report``, a refused entry; ``dpaftg reproduce --dry-run``."""

from __future__ import annotations

import json

import pytest

from dpaftg_ctrl.cli import main

PROTOCOL = """
name: smoke
methods: {Expert: expert}
quick: {in_distribution: [square], zero_shot: [hexagon], trials_per_shape: 1, max_duration: 1.5}
"""


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("eval")
    (root / "p.yaml").write_text(PROTOCOL)
    args = ["eval", "--cell", "configs/cells/sim_pair.yaml", "--protocol", str(root / "p.yaml"), "--out",
            str(root / "out"), "--quick", "--quiet"]
    assert main(args) == 0
    return root, args


def test_quick_eval_writes_results_tables_and_plots(quick_run):
    from dpaftg_ctrl.evaluation.results import validate_results

    root, _ = quick_run
    out = root / "out"
    rows = json.loads((out / "trials.json").read_text())
    assert [(r["entry"], r["set"], r["shape"], r["seed"]) for r in rows] == [
        ("Expert", "in_distribution", "square", 100), ("Expert", "zero_shot", "hexagon", 1100)]
    for r in rows:
        assert r["policy"] == "expert" and r["label"] in ("Sq-1", "He-1")
        assert 0 <= r["quality"] <= 3 and r["outcome"] in ("success", "unsafe_completion", "abort", "incomplete")
        assert r["duration_s"] <= 1.5 + 1e-6 and r["peak_force_n"] >= 0.0 and r["plans"] >= 1
    tables = json.loads((out / "tables.json").read_text())
    assert tables["quick"] is True and tables["entries"] == {"Expert": "expert"}
    assert tables["method_comparison"][0]["trials"] == 1
    assert tables["generalization"]["rows"][0]["per_shape"]["hexagon"]["trials"] == 1
    md = (out / "tables.md").read_text()
    assert "## Table 2: overall in-distribution performance" in md and "| Expert | 1 |" in md
    for name in ("success.png", "zero_shot.png", "peak_force.png"):
        assert (out / name).stat().st_size > 0
    results = json.loads((out / "results.json").read_text())
    assert validate_results(results, shapes=("hexagon",), full_method="Expert") == []
    block = results["methods"]["Expert"]["in_distribution"]
    assert block["trials"] == 1 and block["success"] == float(rows[0]["success"])
    assert results["methods"]["Expert"]["hexagon"]["trials"] == 1
    prov = json.loads((out / "provenance.json").read_text())
    (run,) = prov["eval_runs"]
    assert run["command"].startswith("dpaftg eval --cell") and run["trials_run"] == 2 and run["wall_s"] > 0
    assert "## How these numbers were made" in md and "dpaftg eval --cell" in md
    # one file per trial, holding its row and what it was made with
    files = sorted((out / "trials").rglob("*.json"))
    assert len(files) == 2
    doc = json.loads(files[0].read_text())
    assert doc["row"] in rows and doc["fingerprint"]["policy"] == "expert"


def test_a_restart_runs_nothing_again_and_tables_only_reaggregates(quick_run):
    root, args = quick_run
    out = root / "out"
    before = json.loads((out / "trials.json").read_text())
    assert main(args) == 0  # the same arguments again: every trial is taken from its file
    assert json.loads((out / "trials.json").read_text()) == before  # same rows, wall times included
    runs = json.loads((out / "eval_runs.json").read_text())
    assert (runs[-1]["trials_run"], runs[-1]["trials_resumed"]) == (0, 2)
    (out / "tables.md").unlink()
    assert main([*args, "--tables-only"]) == 0
    assert (out / "tables.md").is_file()


def test_report_writes_a_docs_results_style_directory(quick_run, tmp_path):
    root, _ = quick_run
    (tmp_path / "timings.json").write_text(json.dumps([{"stage": "collect", "step": "collect 3 demos",
                                                         "minutes": 1.5, "rc": 0, "command": "dpaftg collect"}]))
    (tmp_path / "notes.md").write_text("The simulated bonds are weaker than the real magnets.\n")
    assert main(["report", "--eval", str(root / "out"), "--out", str(tmp_path / "results"), "--timings",
                 str(tmp_path / "timings.json"), "--notes", str(tmp_path / "notes.md")]) == 0
    res = tmp_path / "results"
    for name in ("results.json", "trials.json", "tables.md", "tables.json", "provenance.json", "success.png"):
        assert (res / name).is_file(), name
    md = (res / "tables.md").read_text()
    assert "weaker than the real magnets" in md and "| collect | collect 3 demos | 1.5 | 0 |" in md
    assert json.loads((res / "trials.json").read_text()) == json.loads((root / "out" / "trials.json").read_text())
    assert main(["report", "--eval", str(tmp_path / "nothing"), "--out", str(tmp_path / "r2")]) == 2


def test_an_entry_that_cannot_be_loaded_is_refused_before_any_trial(tmp_path, capsys):
    (tmp_path / "p.yaml").write_text("methods: {Ghost: runs/no_such_checkpoint}\n")
    rc = main(["eval", "--protocol", str(tmp_path / "p.yaml"), "--out", str(tmp_path / "out"), "--quick",
               "--quiet"])
    assert rc == 2
    assert "Ghost" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()  # nothing written


def test_a_bad_protocol_is_refused_with_its_line(tmp_path, capsys):
    (tmp_path / "p.yaml").write_text("methods: {A: expert}\nquality: {excellent_force: -3}\n")
    assert main(["eval", "--protocol", str(tmp_path / "p.yaml"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "p.yaml:2" in err and "excellent_force" in err


def test_reproduce_dry_run_lists_every_stage(tmp_path, capsys):
    assert main(["reproduce", "--out", str(tmp_path), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "collect 51 demos" in out and out.count("[train]") == 9 and "[eval] evaluate" in out
    protocol = (tmp_path / "protocol.yaml").read_text()
    assert str(tmp_path / "runs" / "dpaftg_no_vq") in protocol
    abl = (tmp_path / "configs" / "dpaftg_fixed_skill.yaml").read_text()
    assert "fixed_skill: most_used" in abl


def test_a_checkpoint_trained_for_another_cell_is_refused_before_any_trial(tmp_path, capsys):
    from policy_toys import write_toy_store

    from dpaftg_ctrl.policies.baselines.config import parse_baseline_config
    from dpaftg_ctrl.policies.baselines.train import train_baseline

    write_toy_store(tmp_path / "store", episodes=2, windows=3)
    cfg = parse_baseline_config("policy: bc\ndata: {window_stride: 6, val_fraction: 0.0}\nhidden: 8\n"
                                "train: {epochs: 1, batch_size: 64}")
    train_baseline(cfg, tmp_path / "store", tmp_path / "bc", progress=False)
    (tmp_path / "p.yaml").write_text(f"methods: {{BC: {tmp_path / 'bc'}}}\n")
    rc = main(["eval", "--protocol", str(tmp_path / "p.yaml"), "--out", str(tmp_path / "out"), "--quick",
               "--quiet"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "entry 'BC'" in err and "does not match the policy's data" in err
    assert not (tmp_path / "out").exists()


WALL = ("wall_s", "real_time_factor")


def test_jobs_spread_trials_over_processes_with_the_results_of_one_job(quick_run):
    root, args = quick_run
    one = json.loads((root / "out" / "trials.json").read_text())
    out2 = root / "out_jobs2"
    args2 = [a if a != str(root / "out") else str(out2) for a in args]
    assert main([*args2, "--jobs", "2"]) == 0
    two = json.loads((out2 / "trials.json").read_text())
    strip = [{k: v for k, v in r.items() if k not in WALL} for r in one]
    assert [{k: v for k, v in r.items() if k not in WALL} for r in two] == strip


def test_a_trial_does_not_depend_on_the_trials_before_it(quick_run, tmp_path):
    """The hexagon trial run alone gives the row it gave after the square trial (a fresh session per trial)."""
    from dpaftg_ctrl.evaluation.protocol import load_protocol
    from dpaftg_ctrl.evaluation.runner import EvalRunner

    root, _ = quick_run
    one = json.loads((root / "out" / "trials.json").read_text())
    runner = EvalRunner(load_protocol(root / "p.yaml"), "configs/cells/sim_pair.yaml", tmp_path, quick=True,
                        progress=False)
    hexagon = next(t for t in runner.trials if t.shape == "hexagon")
    alone = runner.run_trial(hexagon, None)
    assert {k: v for k, v in alone.items() if k not in WALL} == \
        next({k: v for k, v in r.items() if k not in WALL} for r in one if r["shape"] == "hexagon")


def test_jobs_must_be_positive(capsys):
    with pytest.raises(SystemExit):
        main(["eval", "--protocol", "configs/eval/paper.yaml", "--out", "x", "--jobs", "0"])
    assert "at least 1" in capsys.readouterr().err


def test_a_killed_evaluation_restarts_at_the_first_unfinished_trial(quick_run, tmp_path, monkeypatch):
    """Interrupted after its first trial, the same run again runs only the second; a trial file made with
    other settings (here: another trial length) does not count as finished."""
    from dpaftg_ctrl.evaluation.protocol import load_protocol
    from dpaftg_ctrl.evaluation.runner import EvalRunner, trial_file

    root, _ = quick_run
    protocol = load_protocol(root / "p.yaml")
    ran = []
    real = EvalRunner.run_trial

    def counting(self, trial, policy):
        ran.append(trial.key)
        return real(self, trial, policy)

    monkeypatch.setattr(EvalRunner, "run_trial", counting)

    def kill(trial, row):
        raise KeyboardInterrupt

    first = EvalRunner(protocol, "configs/cells/sim_pair.yaml", tmp_path, quick=True, progress=False,
                       max_duration=0.5)
    with pytest.raises(KeyboardInterrupt):
        first.run(on_trial=kill)
    assert len(ran) == 1 and trial_file(tmp_path, first.trials[0]).is_file()
    assert not trial_file(tmp_path, first.trials[1]).exists()
    assert not list(tmp_path.rglob("*.tmp"))  # written whole or not at all
    again = EvalRunner(protocol, "configs/cells/sim_pair.yaml", tmp_path, quick=True, progress=False,
                       max_duration=0.5)
    rows = again.run()
    assert ran == [first.trials[0].key, first.trials[1].key] and again.resumed == 1
    assert [(r["shape"], r["seed"]) for r in rows] == [("square", 100), ("hexagon", 1100)]
    longer = EvalRunner(protocol, "configs/cells/sim_pair.yaml", tmp_path, quick=True, progress=False,
                        max_duration=0.6)
    longer.run()
    assert longer.resumed == 0 and len(ran) == 4  # other settings: stale files, both trials run again
