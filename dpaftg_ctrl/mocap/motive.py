"""OptiTrack Motive CSV exports: reader (rigid bodies and their labelled markers) and a writer for tests.

The layout Motive writes (export format 1.2x, seen in real exports such as the one shipped with the pathviewr
R package, and described on docs.optitrack.com "Data Export: CSV"):

    line 1   Format Version,1.23,Take Name,...,Capture Frame Rate,120.000000,Export Frame Rate,120.000000,
             Capture Start Time,2024-05-02 03.14.15.926 PM,...,Rotation Type,Quaternion,Length Units,Meters,
             Coordinate Space,Global
    line 2   (empty)
    line 3   ,Type,Rigid Body,Rigid Body,...,Marker,...
    line 4   ,Name,chisel,chisel,...,chisel:Marker1,...
    line 5   ,ID,1,1,...
    line 6   ,,Rotation,Rotation,Rotation,Rotation,Position,Position,Position,Mean Marker Error,Position,...
    line 7   Frame,Time (Seconds),X,Y,Z,W,X,Y,Z,,X,Y,Z,...
    line 8-  one row per frame; a cell is empty where the body or marker was not tracked

Quaternions are in X, Y, Z, W order. Only ``Rotation Type`` Quaternion and ``Coordinate Space`` Global are
accepted (Euler angles lose the sign conventions we need; local coordinates need the parent's pose); lengths
are converted to metres from the ``Length Units`` entry. Everything else Motive may add (Marker Quality,
Rigid Body Marker columns, skeletons) is read where it is understood and otherwise ignored.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["MotiveFormatError", "MotiveTake", "RigidBodyTrack", "read_motive_csv", "write_motive_csv"]

_UNITS = {"meters": 1.0, "metres": 1.0, "centimeters": 0.01, "centimetres": 0.01, "millimeters": 0.001,
          "millimetres": 0.001}


class MotiveFormatError(ValueError):
    """A file that is not a Motive CSV export we can read; the message names the file and line."""

    def __init__(self, file: str, line: int | None, reason: str) -> None:
        self.file, self.line, self.reason = file, line, reason
        super().__init__(f"{file}:{line or 0}: {reason}")


@dataclass
class RigidBodyTrack:
    """One rigid body of a take, in the MoCap frame, metres. NaN rows where Motive did not track it."""

    name: str
    position: np.ndarray  # (N, 3)
    quat_xyzw: np.ndarray  # (N, 4)
    mean_error: np.ndarray | None = None  # (N,) mean marker error (m)
    markers: dict[str, np.ndarray] = field(default_factory=dict)  # label -> (N, 3) labelled marker positions

    def valid(self) -> np.ndarray:
        return np.all(np.isfinite(self.position), axis=1) & np.all(np.isfinite(self.quat_xyzw), axis=1)


@dataclass
class MotiveTake:
    file: str
    header: dict[str, str]
    frame: np.ndarray  # (N,) int
    t: np.ndarray  # (N,) s, Motive's clock (0 at the take's first frame)
    rigid_bodies: dict[str, RigidBodyTrack]

    @property
    def rate_hz(self) -> float:
        for key in ("Export Frame Rate", "Capture Frame Rate"):
            if key in self.header:
                try:
                    return float(self.header[key])
                except ValueError:
                    pass
        dt = np.diff(self.t)
        return float(1.0 / np.median(dt)) if dt.size else math.nan

    def body(self, name: str) -> RigidBodyTrack:
        try:
            return self.rigid_bodies[name]
        except KeyError:
            raise KeyError(f"{self.file}: no rigid body '{name}' (rigid bodies: {sorted(self.rigid_bodies)})") \
                from None


def _float(cell: str) -> float:
    cell = cell.strip()
    return float(cell) if cell else math.nan


def read_motive_csv(path: str | Path) -> MotiveTake:
    """Read a Motive CSV export. Raises :class:`MotiveFormatError` (file, line, reason) on a layout fault."""
    file = str(path)
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise MotiveFormatError(file, None, f"cannot read file: {exc.strerror or exc}") from exc
    except (csv.Error, UnicodeDecodeError) as exc:
        raise MotiveFormatError(file, None, f"not a CSV text file ({exc})") from exc
    if not rows or not rows[0] or rows[0][0].strip() != "Format Version":
        raise MotiveFormatError(file, 1, "not a Motive CSV export: line 1 must start with 'Format Version'")
    first = [c.strip() for c in rows[0]]
    header = {first[i]: first[i + 1] for i in range(0, len(first) - 1, 2) if first[i]}
    rot_type = header.get("Rotation Type", "Quaternion")
    if rot_type.lower() != "quaternion":
        raise MotiveFormatError(file, 1, f"Rotation Type '{rot_type}' is not supported: export with "
                                         "Rotation Type Quaternion")
    space = header.get("Coordinate Space", "Global")
    if space.lower() != "global":
        raise MotiveFormatError(file, 1, f"Coordinate Space '{space}' is not supported: export in Global space")
    units = header.get("Length Units", "Meters")
    scale = _UNITS.get(units.lower())
    if scale is None:
        raise MotiveFormatError(file, 1, f"unknown Length Units '{units}' (known: {sorted(_UNITS)})")

    def find(label: str) -> int | None:
        for i, row in enumerate(rows[1:12], start=1):
            if len(row) > 1 and row[0].strip() == "" and row[1].strip() == label:
                return i
        return None

    i_type, i_name = find("Type"), find("Name")
    i_frame = next((i for i, r in enumerate(rows[1:14], start=1) if r and r[0].strip() == "Frame"), None)
    if i_type is None or i_name is None or i_frame is None:
        missing = [n for n, i in (("Type", i_type), ("Name", i_name), ("Frame", i_frame)) if i is None]
        raise MotiveFormatError(file, 2, f"header rows {missing} not found in the first lines")
    i_cat = i_frame - 1
    ncol = len(rows[i_frame])
    types, names, cats, axes = (
        [c.strip() for c in (rows[i] + [""] * ncol)[:ncol]] for i in (i_type, i_name, i_cat, i_frame))
    if axes[1] != "Time (Seconds)":
        raise MotiveFormatError(file, i_frame + 1, f"second column must be 'Time (Seconds)', got '{axes[1]}'")
    data_rows = rows[i_frame + 1:]
    n = len(data_rows)
    values = np.full((n, ncol), np.nan)
    for k, row in enumerate(data_rows):
        if not row or all(not c.strip() for c in row):
            raise MotiveFormatError(file, i_frame + 2 + k, "empty data row")
        try:
            vals = [_float(c) for c in row[:ncol]]
        except ValueError as exc:
            raise MotiveFormatError(file, i_frame + 2 + k, f"not a number ({exc})") from None
        values[k, :len(vals)] = vals
    if n == 0:
        raise MotiveFormatError(file, i_frame + 1, "no data rows")
    frame = values[:, 0]
    t = values[:, 1]
    if not (np.all(np.isfinite(t)) and np.all(np.diff(t) > 0)):
        bad = int(np.argmax(~np.isfinite(t) | np.r_[False, np.diff(t) <= 0]))
        raise MotiveFormatError(file, i_frame + 2 + bad, "time stamps must be finite and increasing")

    bodies: dict[str, RigidBodyTrack] = {}
    columns: dict[tuple[str, str], dict[tuple[str, str], int]] = {}
    for j in range(2, ncol):
        columns.setdefault((types[j], names[j]), {})[(cats[j], axes[j])] = j
    for (kind, name), cols in columns.items():
        if kind != "Rigid Body":
            continue
        need = [("Rotation", a) for a in "XYZW"] + [("Position", a) for a in "XYZ"]
        missing = [f"{c} {a}" for c, a in need if (c, a) not in cols]
        if missing:
            raise MotiveFormatError(file, i_cat + 1, f"rigid body '{name}' lacks columns {missing}")
        quat = values[:, [cols[("Rotation", a)] for a in "XYZW"]]
        pos = values[:, [cols[("Position", a)] for a in "XYZ"]] * scale
        err_col = cols.get(("Mean Marker Error", ""))
        err = values[:, err_col] * scale if err_col is not None else None
        bad = ~(np.all(np.isfinite(quat), axis=1) & np.all(np.isfinite(pos), axis=1))
        quat[bad] = np.nan
        pos[bad] = np.nan
        norms = np.linalg.norm(quat, axis=1)
        ok = ~bad
        if np.any(ok & (np.abs(norms - 1.0) > 1e-3)):
            k = int(np.argmax(ok & (np.abs(norms - 1.0) > 1e-3)))
            raise MotiveFormatError(file, i_frame + 2 + k, f"rigid body '{name}': quaternion norm "
                                                           f"{norms[k]:.4f} is not 1")
        quat[ok] /= norms[ok, None]
        bodies[name] = RigidBodyTrack(name, pos, quat, err)
    for (kind, name), cols in columns.items():
        if kind != "Marker" or ":" not in name:
            continue
        body, label = name.split(":", 1)
        if body in bodies and all(("Position", a) in cols for a in "XYZ"):
            bodies[body].markers[label] = values[:, [cols[("Position", a)] for a in "XYZ"]] * scale
    if not bodies:
        raise MotiveFormatError(file, i_type + 1, "no Rigid Body columns: export with Rigid Bodies enabled")
    return MotiveTake(file, header, frame.astype(np.int64), t, bodies)


def _fmt(v: float) -> str:
    return "" if not math.isfinite(v) else f"{v:.6f}"


def write_motive_csv(path: str | Path, t: np.ndarray, bodies: Sequence[RigidBodyTrack], *, rate_hz: float,
                     take_name: str = "take", start_frame: int = 0,
                     extra_header: Mapping[str, str] | None = None) -> None:
    """Write a Motive-layout CSV (format 1.23, quaternions, metres, global space); NaN becomes an empty cell.

    Used by the tests and the documentation's worked example to make exports in the real layout."""
    n = len(t)
    head = {"Format Version": "1.23", "Take Name": take_name, "Take Notes": "",
            "Capture Frame Rate": f"{rate_hz:.6f}", "Export Frame Rate": f"{rate_hz:.6f}",
            "Capture Start Time": "2024-05-02 03.14.15.926 PM", "Total Frames in Take": str(n),
            "Total Exported Frames": str(n), "Rotation Type": "Quaternion", "Length Units": "Meters",
            "Coordinate Space": "Global", **(extra_header or {})}
    types, names, ids, cats = ["", "Type"], ["", "Name"], ["", "ID"], ["", ""]
    axes = ["Frame", "Time (Seconds)"]
    blocks: list[np.ndarray] = []
    for b_id, body in enumerate(bodies, start=1):
        err = body.mean_error if body.mean_error is not None else np.where(body.valid(), 1e-4, np.nan)
        cols = np.column_stack([body.quat_xyzw, body.position, err])
        blocks.append(cols)
        types += ["Rigid Body"] * 8
        names += [body.name] * 8
        ids += [str(b_id)] * 8
        cats += ["Rotation"] * 4 + ["Position"] * 3 + ["Mean Marker Error"]
        axes += ["X", "Y", "Z", "W", "X", "Y", "Z", ""]
        for m_id, (label, pos) in enumerate(body.markers.items(), start=1):
            blocks.append(np.column_stack([pos, np.where(np.all(np.isfinite(pos), axis=1), 1.0, np.nan)]))
            types += ["Marker"] * 4
            names += [f"{body.name}:{label}"] * 4
            ids += [f"{b_id}{m_id:03d}"] * 4
            cats += ["Position"] * 3 + ["Marker Quality"]
            axes += ["X", "Y", "Z", ""]
    data = np.column_stack(blocks) if blocks else np.zeros((n, 0))
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow([x for kv in head.items() for x in kv])
        w.writerow([])
        for row in (types, names, ids, cats, axes):
            w.writerow(row)
        for k in range(n):
            w.writerow([str(start_frame + k), f"{t[k]:.6f}", *(_fmt(v) for v in data[k])])
