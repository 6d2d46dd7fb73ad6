"""Workpiece geometry and validation: refused before any world is built, with a clear message."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dpaftg_ctrl.config.simulation import SimulationConfig
from dpaftg_ctrl.drivers.sim.geometry import (
    BUILTIN_SHAPES,
    WorkpieceError,
    builtin_polygon,
    layout_sheet,
    polygon_area,
    validate_polygon,
)
from dpaftg_ctrl.drivers.sim.workpiece import resolve_workpiece

ROOT = Path(__file__).resolve().parents[1]
SIM = SimulationConfig()


@pytest.mark.parametrize("shape", BUILTIN_SHAPES)
def test_builtin_shapes_are_valid_ccw_and_lab_sized(shape: str):
    wp = resolve_workpiece(shape, SIM)
    assert polygon_area(wp.polygon) > 0.015  # > 150 cm^2
    assert np.all(np.abs(wp.polygon) < 0.12)
    layout = wp.layout()
    assert len(layout.flaps) == 16
    spacing = np.diff([f.s for f in layout.flaps])
    assert np.allclose(spacing, 1 / 16)  # evenly spaced along the perimeter


def test_square_flaps_fall_between_corners_and_magnets_sit_inside():
    layout = resolve_workpiece("square", SIM).layout()
    for flap in layout.flaps:
        # 4 magnets per side: every flap is a trapezoid on one edge, its outward normal axis-aligned
        assert np.isclose(np.abs(flap.normal).max(), 1.0)
        assert np.max(np.abs(flap.magnet)) < 0.08 - 0.005


@pytest.mark.parametrize(("vertices", "message"), [
    ([[0, 0], [0.1, 0]], "at least 3 vertices"),
    ([[-0.1, -0.1], [0.1, 0.1], [0.1, -0.1], [-0.1, 0.1]], "intersects itself"),
    ([[0, 0], [0.01, 0], [0.01, 0.01], [0, 0.01]], "too small"),
    ([[0, 0], [0.1, 0], [float("nan"), 0.1]], "NaN"),
    ([[0, 0], [0.2, 0], [0.2, 0], [0, 0.2]], "repeated vertex"),
    ([[0, 0], [0.3, 0], [0.3, 0.04], [0, 0.04]], "too narrow"),
    ("abc", "pairs"),
])
def test_degenerate_polygons_are_refused(vertices, message):
    with pytest.raises(WorkpieceError, match=message):
        validate_polygon(vertices)


def test_clockwise_input_is_normalised():
    poly = builtin_polygon("hexagon")[::-1]
    assert polygon_area(validate_polygon(poly)) > 0


def test_unknown_shape_is_refused_with_the_known_names():
    with pytest.raises(WorkpieceError, match=r"unknown shape 'pentagram'.*square"):
        resolve_workpiece("pentagram", SIM)


def test_workpiece_file_with_vertices_and_overrides(tmp_path: Path):
    wp = resolve_workpiece(ROOT / "configs/workpieces/l_bracket.yaml", SIM)
    assert wp.name == "l_bracket" and wp.bonds.strength_mean == 8.0
    assert wp.sheet == SIM.sheet  # not given: the cell's default
    assert len(wp.layout().flaps) == 16
    bad = tmp_path / "bad.yaml"
    bad.write_text("shape: polygon\nvertices: [[0, 0], [0.1, 0.1], [0.1, 0], [0, 0.1]]\n")
    with pytest.raises(WorkpieceError, match="intersects itself"):
        resolve_workpiece(bad, SIM)
    bad.write_text("shape: polygon\nvertices: [[0, 0], [0.1, 0], [0.1, 0.1]]\ncolour: red\n")
    with pytest.raises(WorkpieceError, match="colour"):
        resolve_workpiece(bad, SIM)
    bad.write_text("shape: polygon\n")
    with pytest.raises(WorkpieceError, match="needs 'vertices"):
        resolve_workpiece(bad, SIM)


@pytest.mark.parametrize("name", ["square", "circle", "octagon", "hexagon", "triangle", "pentagon",
                                  "triangle_edge_aligned"])
def test_shipped_workpiece_files_load(name: str):
    wp = resolve_workpiece(ROOT / f"configs/workpieces/{name}.yaml", SIM)
    assert len(wp.polygon) >= 3


def test_the_edge_aligned_triangle_is_the_triangle_with_its_first_edge_where_the_training_shapes_have_theirs():
    """The built-in triangle, centred like the others, has its chisel-facing edge 25 mm further from the chisel
    than any training shape's; the file's triangle is the same sheet moved onto their line."""
    aligned = resolve_workpiece(ROOT / "configs/workpieces/triangle_edge_aligned.yaml", SIM).polygon
    builtin = resolve_workpiece("triangle", SIM).polygon
    near = {s: -resolve_workpiece(s, SIM).polygon[:, 1].min() for s in ("square", "circle", "octagon")}
    assert all(0.079 < d < 0.086 for d in near.values())
    assert -builtin[:, 1].min() == pytest.approx(0.055, abs=1e-4)
    assert -aligned[:, 1].min() == pytest.approx(near["square"], abs=1e-4)

    def sides(poly: np.ndarray) -> np.ndarray:
        return np.sort(np.linalg.norm(np.roll(poly, -1, axis=0) - poly, axis=1))

    np.testing.assert_allclose(sides(aligned), sides(builtin), atol=1e-4)  # the same sheet, moved


def test_episode_draw_is_seeded_and_hidden_strengths_vary_smoothly():
    wp = resolve_workpiece("circle", SIM)
    a = wp.sample(np.random.default_rng(3))
    b = wp.sample(np.random.default_rng(3))
    c = wp.sample(np.random.default_rng(4))
    assert np.array_equal(a.strengths, b.strengths) and a.offset == b.offset
    assert not np.array_equal(a.strengths, c.strengths)
    assert np.all(a.strengths >= SIM.bonds.strength_min)
    assert abs(a.scale - 1) <= SIM.jitter.scale and abs(a.yaw) <= SIM.jitter.yaw


def test_layout_scales_with_the_draw():
    wp = resolve_workpiece("square", SIM)
    small, big = wp.layout(0.9), wp.layout(1.1)
    assert big.perimeter == pytest.approx(small.perimeter * 1.1 / 0.9)
    assert isinstance(layout_sheet(wp.polygon, 8, 0.02, 0.008).flaps[0].outline, np.ndarray)
