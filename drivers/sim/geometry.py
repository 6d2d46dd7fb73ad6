"""Workpiece geometry: simple polygons, the built-in shapes, their validation, magnets and flaps.

Everything here is plain numpy (no pybullet), so that a bad workpiece is refused before a world is built.
Polygons are (N, 2) arrays in the sheet frame (metres), counter-clockwise, without a repeated last vertex.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "BUILTIN_SHAPES",
    "TEST_SHAPES",
    "TRAINING_SHAPES",
    "FlapGeometry",
    "SheetLayout",
    "WorkpieceError",
    "builtin_polygon",
    "layout_sheet",
    "polygon_area",
    "validate_polygon",
]

TRAINING_SHAPES = ("square", "circle", "octagon")
TEST_SHAPES = ("hexagon", "triangle")
BUILTIN_SHAPES = TRAINING_SHAPES + TEST_SHAPES


class WorkpieceError(ValueError):
    """A workpiece that cannot be simulated (unknown shape, degenerate polygon, too small for its bonds)."""


def _regular(n: int, circumradius: float, flat_side_down: bool = True) -> np.ndarray:
    """Regular n-gon, CCW; with ``flat_side_down`` one edge faces -y (the chisel arm's side)."""
    offset = -math.pi / 2 - math.pi / n if flat_side_down else 0.0
    ang = offset + 2 * math.pi * np.arange(n) / n
    return np.stack([circumradius * np.cos(ang), circumradius * np.sin(ang)], axis=1)


def builtin_polygon(shape: str) -> np.ndarray:
    """The five sheets of the paper, sized like lab sheets (about 0.16-0.2 m across)."""
    if shape == "square":
        return _regular(4, 0.08 * math.sqrt(2))  # 160 mm side
    if shape == "circle":
        return _regular(48, 0.085)
    if shape == "octagon":
        return _regular(8, 0.088)
    if shape == "hexagon":
        return _regular(6, 0.092)
    if shape == "triangle":
        return _regular(3, 0.11)  # 190 mm side, 60 degree corners
    raise WorkpieceError(f"unknown shape '{shape}'; built-in shapes: {', '.join(BUILTIN_SHAPES)} "
                         f"(or 'polygon' with vertices in a workpiece file)")


def polygon_area(poly: np.ndarray) -> float:
    """Signed area (positive for counter-clockwise)."""
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def _segments_cross(p1: np.ndarray, p2: np.ndarray, q1: np.ndarray, q2: np.ndarray) -> bool:
    def orient(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
        return float((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))

    d1, d2 = orient(q1, q2, p1), orient(q1, q2, p2)
    d3, d4 = orient(p1, p2, q1), orient(p1, p2, q2)
    if ((d1 > 0) != (d2 > 0)) and ((d3 > 0) != (d4 > 0)) and 0 not in (d1, d2, d3, d4):
        return True

    def on_segment(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: float) -> bool:
        return abs(d) < 1e-15 and min(a[0], b[0]) - 1e-15 <= c[0] <= max(a[0], b[0]) + 1e-15 and \
            min(a[1], b[1]) - 1e-15 <= c[1] <= max(a[1], b[1]) + 1e-15

    return on_segment(q1, q2, p1, d1) or on_segment(q1, q2, p2, d2) or on_segment(p1, p2, q1, d3) or \
        on_segment(p1, p2, q2, d4)


def is_simple(poly: np.ndarray) -> bool:
    """No two non-adjacent edges touch or cross (O(n^2); workpieces have tens of vertices)."""
    n = len(poly)
    for i in range(n):
        a1, a2 = poly[i], poly[(i + 1) % n]
        for j in range(i + 1, n):
            if j == i or (j + 1) % n == i or (i + 1) % n == j:
                continue
            if _segments_cross(a1, a2, poly[j], poly[(j + 1) % n]):
                return False
    return True


def inset_polygon(poly: np.ndarray, distance: float) -> np.ndarray:
    """Miter offset of a CCW polygon by ``distance`` inwards (exact for convex polygons)."""
    n = len(poly)
    edges = np.roll(poly, -1, axis=0) - poly
    tangents = edges / np.linalg.norm(edges, axis=1, keepdims=True)
    normals = np.stack([-tangents[:, 1], tangents[:, 0]], axis=1)  # inward for CCW
    out = np.empty_like(poly)
    for i in range(n):
        n_prev, n_next = normals[i - 1], normals[i]
        bis = n_prev + n_next
        norm = np.linalg.norm(bis)
        if norm < 1e-9:
            raise WorkpieceError("polygon folds back on itself (a 360 degree spike)")
        bis /= norm
        cos_half = float(np.dot(bis, n_next))
        if cos_half < 0.2:
            raise WorkpieceError(f"vertex {i} is too sharp for the flap width (corner angle below ~23 degrees)")
        out[i] = poly[i] + bis * distance / cos_half
    return out


def validate_polygon(vertices: object, *, bond_count: int = 16, flap_width: float = 0.025,
                     min_spacing: float = 0.012, source: str = "workpiece") -> np.ndarray:
    """Check and normalise a polygon; return it counter-clockwise as an (N, 2) float array.

    Refuses fewer than 3 vertices, non-finite values, repeated vertices, self-intersection, and sheets too
    small for their bonds (magnet spacing below ``min_spacing`` or no room inside the flaps).
    """
    try:
        poly = np.array(vertices, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise WorkpieceError(f"{source}: vertices must be a list of [x, y] pairs ({exc})") from None
    if poly.ndim != 2 or poly.shape[1] != 2:
        raise WorkpieceError(f"{source}: vertices must be a list of [x, y] pairs, got shape {poly.shape}")
    if len(poly) > 1 and np.allclose(poly[0], poly[-1]):
        poly = poly[:-1]  # a closed ring
    if len(poly) < 3:
        raise WorkpieceError(f"{source}: a polygon needs at least 3 vertices, got {len(poly)}")
    if not np.all(np.isfinite(poly)):
        raise WorkpieceError(f"{source}: vertices contain NaN or inf")
    if np.any(np.abs(poly) > 1.0):
        raise WorkpieceError(f"{source}: vertices must be metres in the sheet frame (|x|, |y| <= 1 m)")
    edge_len = np.linalg.norm(np.roll(poly, -1, axis=0) - poly, axis=1)
    if np.any(edge_len < 1e-4):
        raise WorkpieceError(f"{source}: repeated vertex (an edge shorter than 0.1 mm) at index "
                             f"{int(np.argmin(edge_len))}")
    if not is_simple(poly):
        raise WorkpieceError(f"{source}: the polygon intersects itself")
    area = polygon_area(poly)
    if area < 0:
        poly = poly[::-1].copy()
        area = -area
    perimeter = float(edge_len.sum())
    if area < 1e-5 or perimeter / bond_count < min_spacing:
        raise WorkpieceError(f"{source}: too small for {bond_count} bonds (perimeter {perimeter * 1000:.0f} mm, "
                             f"area {area * 1e4:.1f} cm^2; needs >= {min_spacing * 1000:.0f} mm per magnet)")
    inner = inset_polygon(poly, flap_width)
    if polygon_area(inner) < 0.15 * area or not is_simple(inner):
        raise WorkpieceError(f"{source}: too small or too narrow for {flap_width * 1000:.0f} mm flaps along "
                             f"its edges")
    return poly


def load_workpiece_file(path: str | Path) -> dict:
    """Read a workpiece YAML (safe loader) into a plain dict; validation is the caller's."""
    import yaml

    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise WorkpieceError(f"{path}: cannot read the workpiece file ({exc})") from None
    except yaml.YAMLError as exc:
        raise WorkpieceError(f"{path}: not valid YAML ({exc})") from None
    if not isinstance(data, dict):
        raise WorkpieceError(f"{path}: expected a mapping with 'shape' and 'vertices'")
    return data


@dataclass(frozen=True)
class FlapGeometry:
    """One flap of the perimeter band, in the sheet frame (2-D, metres).

    ``outline`` is its convex outline (CCW), ``hinge`` a point on the hinge line and ``axis`` its unit
    direction (the flap's outer edge lifts for a positive rotation about it), ``magnet`` the bond point,
    ``s`` the magnet's arc position along the perimeter (0..1).
    """

    outline: np.ndarray
    hinge: np.ndarray
    axis: np.ndarray
    magnet: np.ndarray
    edge_point: np.ndarray  # the outer edge point next to the magnet
    normal: np.ndarray  # outward normal of the edge at the magnet
    s: float


@dataclass(frozen=True)
class SheetLayout:
    polygon: np.ndarray
    inner: np.ndarray
    flaps: tuple[FlapGeometry, ...]
    perimeter: float
    area: float


def _point_at(poly: np.ndarray, cum: np.ndarray, s: float) -> tuple[np.ndarray, int]:
    """Point at arc length ``s`` along the closed polygon and the index of its edge."""
    s = s % cum[-1]
    i = int(np.searchsorted(cum, s, side="right") - 1)
    i = min(i, len(poly) - 1)
    a, b = poly[i], poly[(i + 1) % len(poly)]
    seg = cum[i + 1] - cum[i]
    return a + (b - a) * ((s - cum[i]) / seg), i


def _convex_hull(points: np.ndarray) -> np.ndarray:
    pts = sorted({(round(float(x), 12), round(float(y), 12)) for x, y in points})
    if len(pts) < 3:
        return np.array(pts)

    def cross(o: tuple, a: tuple, b: tuple) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    upper: list = []
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


def layout_sheet(poly: np.ndarray, bond_count: int, flap_width: float, magnet_inset: float) -> SheetLayout:
    """Place ``bond_count`` magnets evenly along the perimeter and cut the edge band into one flap each.

    The first magnet sits half a spacing after vertex 0, so that on polygons whose edges hold a whole number
    of magnets (square, octagon) the flap boundaries fall on the corners.
    """
    inner = inset_polygon(poly, flap_width)
    n = len(poly)
    edge_len = np.linalg.norm(np.roll(poly, -1, axis=0) - poly, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(edge_len)])
    perimeter = float(cum[-1])
    spacing = perimeter / bond_count
    flaps = []
    for k in range(bond_count):
        s0, s1 = k * spacing, (k + 1) * spacing
        sm = 0.5 * (s0 + s1)
        pts_outer, pts_inner = [], []
        for s in (s0, s1):
            p, i = _point_at(poly, cum, s)
            t = (s % perimeter - cum[i]) / edge_len[i]
            q = inner[i] + (inner[(i + 1) % n] - inner[i]) * t
            pts_outer.append(p)
            pts_inner.append(q)
        # corners strictly inside the interval belong to this flap
        for i in range(n):
            for c in (cum[i], cum[i] + perimeter):
                if s0 + 1e-9 < c < s1 - 1e-9:
                    pts_outer.append(poly[i])
                    pts_inner.append(inner[i])
        outline = _convex_hull(np.array(pts_outer + pts_inner))
        hinge_a, hinge_b = pts_inner[0], pts_inner[1]
        axis = hinge_a - hinge_b  # CCW: interior to the left of the tangent, so the edge lifts about -tangent
        axis = axis / np.linalg.norm(axis)
        pm, im = _point_at(poly, cum, sm)
        tangent = (poly[(im + 1) % n] - poly[im]) / edge_len[im]
        inward = np.array([-tangent[1], tangent[0]])
        magnet = pm + inward * magnet_inset
        flaps.append(FlapGeometry(outline=outline, hinge=hinge_a.copy(), axis=axis, magnet=magnet,
                                  edge_point=pm, normal=-inward, s=sm / perimeter))
    return SheetLayout(polygon=poly, inner=inner, flaps=tuple(flaps), perimeter=perimeter,
                       area=polygon_area(poly))
