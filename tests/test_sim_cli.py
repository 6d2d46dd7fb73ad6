"""``dpaftg sim`` refuses bad workpieces before any world is built."""

from __future__ import annotations

from pathlib import Path

from dpaftg_ctrl.cli import main

ROOT = Path(__file__).resolve().parents[1]


def test_unknown_shape_is_refused(tmp_path: Path, capsys):
    rc = main(["sim", "--cell", str(ROOT / "configs/cells/sim_pair.yaml"), "--shape", "pentagram",
               "--out", str(tmp_path / "out")])
    assert rc == 2
    err = capsys.readouterr().err
    assert "unknown shape 'pentagram'" in err and "square" in err
    assert not (tmp_path / "out" / "results.json").exists()


def test_degenerate_workpiece_file_is_refused(tmp_path: Path, capsys):
    wp = tmp_path / "bowtie.yaml"
    wp.write_text("shape: polygon\nvertices: [[-0.1, -0.1], [0.1, 0.1], [0.1, -0.1], [-0.1, 0.1]]\n")
    rc = main(["sim", "--cell", str(ROOT / "configs/cells/sim_pair.yaml"), "--workpiece", str(wp),
               "--out", str(tmp_path / "out")])
    assert rc == 2
    assert "intersects itself" in capsys.readouterr().err


def test_every_episode_runs_in_a_fresh_world_with_the_policy_loaded_once(tmp_path: Path, monkeypatch):
    """A reused world starts from the last episode's PyBullet residue (docs/simulation.md): ``--episodes 2
    --seed 0`` must run seed 1 as ``--seed 1`` alone does."""
    import dpaftg_ctrl.runtime.session as session_mod

    built, closed = [], []

    class Spy(session_mod.SimSession):
        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            built.append(self)

        def close(self):
            closed.append(self)
            super().close()

    monkeypatch.setattr(session_mod, "SimSession", Spy)
    assert main(["sim", "--cell", str(ROOT / "configs/cells/sim_pair.yaml"), "--shape", "square", "--episodes",
                 "2", "--max-duration", "0.2", "--quiet", "--option", "cameras=false",
                 "--out", str(tmp_path / "out")]) == 0
    assert len(built) == 2 and built[0].policy is built[1].policy
    assert sorted(map(id, closed)) == sorted(map(id, built))  # each world closed once
