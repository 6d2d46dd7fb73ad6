"""The simulated cell's cameras see the task: every world camera frames the whole sheet of every built-in shape
at the worst jitter, unoccluded by the arms at home, and renders it.

A camera looking away from the table (global_right rendered sky for every demonstration until 2026-12-18)
or one whose view the chisel arm filled left the planner without the released edges it must see.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from dpaftg_ctrl.config import load_cell_config
from dpaftg_ctrl.drivers.sim.geometry import BUILTIN_SHAPES
from dpaftg_ctrl.drivers.sim.workpiece import resolve_workpiece

CELL = "configs/cells/sim_pair.yaml"


def _pixels(pose: np.ndarray, fov_deg: float, width: int, height: int, points: np.ndarray) -> np.ndarray:
    """Pinhole projection (camera z forward, y down, as the simulated camera renders): (n, 3) -> (n, 3) of
    (u, v, depth)."""
    rel = (points - pose[:3, 3]) @ pose[:3, :3]
    f = 0.5 * height / math.tan(math.radians(fov_deg) / 2)
    return np.c_[width / 2 + f * rel[:, 0] / rel[:, 2], height / 2 + f * rel[:, 1] / rel[:, 2], rel[:, 2]]


def _sheet_corners(shape: str) -> np.ndarray:
    """Every vertex of the shape at the largest jitter in each direction, on the substrate's surface."""
    cfg = load_cell_config(CELL)
    sim = cfg.simulation
    wp = resolve_workpiece(shape, sim)
    j = wp.jitter
    cx, cy, cz = sim.substrate_center
    out = []
    for s, dx, dy, yaw in itertools.product((1 - j.scale, 1 + j.scale), (-j.xy, j.xy), (-j.xy, j.xy), (-j.yaw, j.yaw)):
        c, n = math.cos(yaw), math.sin(yaw)
        xy = (wp.polygon * s) @ np.array([[c, n], [-n, c]])
        out.append(np.c_[xy[:, 0] + cx + dx, xy[:, 1] + cy + dy, np.full(len(xy), cz)])
    return np.concatenate(out)


@pytest.mark.parametrize("shape", BUILTIN_SHAPES)
def test_every_world_camera_frames_the_whole_sheet(shape: str) -> None:
    cfg = load_cell_config(CELL)
    points = _sheet_corners(shape)
    world = [c for c in cfg.cameras if c.mount == "world"]
    assert len(world) >= 2
    for cam in world:
        uvd = _pixels(cam.pose.matrix(), cam.fov_deg, cam.width, cam.height, points)
        assert (uvd[:, 2] > 0.2).all(), f"{cam.name}: the sheet is behind the camera"
        margin = 0.02 * cam.width
        assert uvd[:, 0].min() > margin and uvd[:, 0].max() < cam.width - margin, (cam.name, uvd[:, 0])
        assert uvd[:, 1].min() > margin and uvd[:, 1].max() < cam.height - margin, (cam.name, uvd[:, 1])
        span = uvd[:, 0].max() - uvd[:, 0].min()
        assert span > 0.3 * cam.width, f"{cam.name}: the sheet spans only {span:.0f} px"


def test_rendered_views_show_the_sheet_not_the_sky_or_an_arm() -> None:
    """Render each world camera at home: the sheet's centre pixel is the sheet (grey, not sky white and not
    the arms' orange), and the view is mostly table and workpiece."""
    from dpaftg_ctrl.cell import Cell
    from dpaftg_ctrl.clock import SimClock

    cfg = load_cell_config(CELL)
    with Cell.from_config(cfg, clock=SimClock()) as cell:
        cell.stepper.advance(1 / 60)
        for cam in (c for c in cfg.cameras if c.mount == "world"):
            frame = cell.cameras[cam.name].read()
            assert frame is not None
            img = frame.color.astype(float)
            centre = _pixels(cam.pose.matrix(), cam.fov_deg, cam.width, cam.height,
                             np.array([cfg.simulation.substrate_center]))[0]
            r, g, b = img[int(centre[1]), int(centre[0])]
            assert max(r, g, b) - min(r, g, b) < 40 and max(r, g, b) < 240, (cam.name, (r, g, b))
            sky = (img.min(axis=2) > 240).mean()
            assert sky < 0.3, f"{cam.name}: {sky:.0%} of the view is empty sky"
