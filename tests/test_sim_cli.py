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
