"""C3D MoCap files (through the maintained ``c3d`` reader, the ``mocap`` extra): labelled markers to rigid bodies.

A C3D file holds 3-D points, not rigid bodies. Each arm's rigid body is therefore solved from its labelled
markers and the body's marker layout, which the calibration file gives (``arms.<arm>.markers``: each marker's
position in the rigid body's frame, metres, as Motive's rigid body definition or the CSV's "Rigid Body Marker"
columns state it): per frame a least-squares fit (Kabsch) of the layout to the markers seen (at least three),
its RMS residual as the mean marker error. Points are matched to a body by their label, ``BODY:MARKER`` (the
Motive and Vicon convention) or ``BODY_MARKER``; a point with a negative residual (the C3D convention for
"not seen") is a gap. Lengths follow ``POINT:UNITS`` (mm, cm, m). Time is the frame index over
``POINT:RATE``, 0 at the first frame. The result is a :class:`~dpaftg_ctrl.mocap.motive.MotiveTake`, so the
track checks (marker swaps included: the labelled markers come along) and the import are the same.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dpaftg_ctrl.mocap.motive import MotiveFormatError, MotiveTake, RigidBodyTrack
from dpaftg_ctrl.mocap.tracks import kabsch, matrix_to_quat

__all__ = ["read_c3d", "write_c3d"]

_UNITS = {"mm": 0.001, "cm": 0.01, "m": 1.0}


def _reader_module(file: str) -> Any:  # the c3d module
    try:
        import c3d
    except ImportError as exc:
        raise MotiveFormatError(file, None, "reading C3D needs the 'c3d' package (pip install 'dpaftg[mocap]')") \
            from exc
    return c3d


def read_c3d(path: str | Path, layouts: Mapping[str, Mapping[str, Sequence[float]]]) -> MotiveTake:
    """Read a C3D file; ``layouts``: rigid body -> marker label -> position in the body frame (m)."""
    file = str(path)
    c3d = _reader_module(file)
    try:
        with open(path, "rb") as fh, warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "No analog data found in file."
            reader = c3d.Reader(fh)
            labels = [str(s).strip() for s in reader.point_labels]
            rate = float(reader.point_rate)
            units = reader.get("POINT:UNITS").string_value.strip().lower() if reader.get("POINT:UNITS") else "mm"
            frames = [(int(i), np.array(p, dtype=np.float64)) for i, p, _ in reader.read_frames(copy=True)]
    except OSError as exc:
        raise MotiveFormatError(file, None, f"cannot read file: {exc.strerror or exc}") from exc
    except (ValueError, KeyError, IndexError, AttributeError, TypeError) as exc:
        raise MotiveFormatError(file, None, f"not a readable C3D file ({type(exc).__name__}: {exc})") from None
    scale = _UNITS.get(units)
    if scale is None:
        raise MotiveFormatError(file, None, f"unknown POINT:UNITS '{units}' (known: {sorted(_UNITS)})")
    if not frames or not math.isfinite(rate) or rate <= 0:
        raise MotiveFormatError(file, None, f"no point frames (POINT:RATE {rate})")
    pts = np.stack([p for _, p in frames])  # (N, points, 5): x, y, z, residual, cameras
    seen = pts[:, :, 3] >= 0
    xyz = np.where(seen[..., None], pts[:, :, :3] * scale, np.nan)
    n = len(frames)
    bodies: dict[str, RigidBodyTrack] = {}
    for body, layout in layouts.items():
        names = list(layout)
        cols = []
        for label in names:
            j = next((i for i, s in enumerate(labels) if s in (f"{body}:{label}", f"{body}_{label}")), None)
            if j is None:
                raise MotiveFormatError(file, None, f"rigid body '{body}': no point labelled '{body}:{label}' "
                                                    f"(points: {labels[:20]})")
            cols.append(j)
        ref = np.array([layout[m] for m in names], dtype=np.float64)
        obs = xyz[:, cols]  # (N, markers, 3)
        pos, quat, err = np.full((n, 3), np.nan), np.full((n, 4), np.nan), np.full(n, np.nan)
        for k in range(n):
            ok = np.all(np.isfinite(obs[k]), axis=1)
            if ok.sum() >= 3:
                r, p, rms = kabsch(ref[ok], obs[k, ok])
                pos[k], quat[k], err[k] = p, matrix_to_quat(r), rms
        bodies[body] = RigidBodyTrack(body, pos, quat, err, {m: obs[:, i] for i, m in enumerate(names)})
    first = frames[0][0]
    return MotiveTake(file, {"Format": "C3D", "Capture Frame Rate": f"{rate:.6f}", "Length Units": units},
                      np.array([i for i, _ in frames], dtype=np.int64), (np.array([i for i, _ in frames]) - first)
                      / rate, bodies)


def write_c3d(path: str | Path, markers: Mapping[str, np.ndarray], *, rate_hz: float) -> None:
    """Write labelled markers (label -> (N, 3) metres, NaN: not seen) as a C3D file in metres (tests, the
    worked example)."""
    c3d = _reader_module(str(path))
    labels = list(markers)
    data = np.stack([np.asarray(markers[m], dtype=np.float64) for m in labels], axis=1)  # (N, points, 3)
    w = c3d.Writer(point_rate=float(rate_hz), point_units="m   ")
    w.set_point_labels(labels)
    frames = []
    for k in range(data.shape[0]):
        p = np.zeros((len(labels), 5), np.float32)
        ok = np.all(np.isfinite(data[k]), axis=1)
        p[ok, :3] = data[k, ok]
        p[~ok, 3] = -1.0
        frames.append((p, np.zeros((0, 0), np.float32)))
    w.add_frames(frames)
    with open(path, "wb") as fh, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "No analog data found in file."
        w.write(fh)
