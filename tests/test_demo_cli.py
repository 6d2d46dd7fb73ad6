"""``dpaftg demo`` (the README's main job), cut to a second of simulated time per run."""

from __future__ import annotations

import json

from dpaftg_ctrl.cli import main
from dpaftg_ctrl.policies.shipped import shipped_checkpoint


def test_demo_runs_the_shipped_policy_and_the_expert_and_prints_one_table(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--shapes", "square", "--max-duration", "1.0"]) == 0
    rows = json.loads((tmp_path / "results.json").read_text())
    try:
        shipped_checkpoint("dpaftg")
        expected = ["expert", "dpaftg"]
    except FileNotFoundError:
        expected = ["expert"]
    assert [r["policy"] for r in rows] == expected
    for r in rows:
        assert r["shape"] == "square" and r["duration_s"] <= 1.0 + 1e-6
        assert (tmp_path / r["policy"] / "square" / "force_profile.png").stat().st_size > 0
    out = capsys.readouterr().out
    assert "| policy | shape | outcome |" in out and "cell sim_pair" in out
