"""``dpaftg eval --quick`` end to end with the scripted expert in the simulated cell (a few simulated seconds
per trial), resume and tables-only re-aggregation, a refused entry; ``dpaftg reproduce --dry-run``."""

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
    root, _ = quick_run
    out = root / "out"
    rows = json.loads((out / "results.json").read_text())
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
    assert "## Overall in-distribution performance" in md and "| Expert | 1 |" in md
    assert (out / "success.png").stat().st_size > 0 and (out / "peak_force.png").stat().st_size > 0


def test_resume_runs_nothing_again_and_tables_only_reaggregates(quick_run):
    root, args = quick_run
    out = root / "out"
    before = json.loads((out / "results.json").read_text())
    assert main([*args, "--resume"]) == 0
    assert json.loads((out / "results.json").read_text()) == before  # same rows, wall times included
    (out / "tables.md").unlink()
    assert main([*args, "--tables-only"]) == 0
    assert (out / "tables.md").is_file()


def test_an_entry_that_cannot_be_loaded_is_refused_before_any_trial(tmp_path, capsys):
    (tmp_path / "p.yaml").write_text("methods: {Ghost: runs/no_such_checkpoint}\n")
    rc = main(["eval", "--protocol", str(tmp_path / "p.yaml"), "--out", str(tmp_path / "out"), "--quick",
               "--quiet"])
    assert rc == 2
    assert "Ghost" in capsys.readouterr().err
    assert not (tmp_path / "out" / "results.json").exists()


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
    assert not (tmp_path / "out" / "results.json").exists()


WALL = ("wall_s", "real_time_factor")


def test_jobs_spread_trials_over_processes_with_the_results_of_one_job(quick_run):
    root, args = quick_run
    one = json.loads((root / "out" / "results.json").read_text())
    out2 = root / "out_jobs2"
    args2 = [a if a != str(root / "out") else str(out2) for a in args]
    assert main([*args2, "--jobs", "2"]) == 0
    two = json.loads((out2 / "results.json").read_text())
    strip = [{k: v for k, v in r.items() if k not in WALL} for r in one]
    assert [{k: v for k, v in r.items() if k not in WALL} for r in two] == strip


def test_a_trial_does_not_depend_on_the_trials_before_it(quick_run, tmp_path):
    """The hexagon trial run alone gives the row it gave after the square trial (a fresh session per trial)."""
    from dpaftg_ctrl.evaluation.protocol import load_protocol
    from dpaftg_ctrl.evaluation.runner import EvalRunner

    root, _ = quick_run
    one = json.loads((root / "out" / "results.json").read_text())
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
