"""Rigid-body tracks made fit for IK: marker swaps re-solved, outliers dropped, short gaps filled, long ones refused.

Every finding is a :class:`TrackFault` (kind, body, time span, frames, what was done) that the importer
stores in the episode and prints; a gap longer than ``max_gap_s`` is a refusal, never papered over.

- Marker swap: with the labelled markers of a body in the export, each body's marker layout (marker positions
  in the body frame) is the median over the take. A frame whose markers are off that layout by more than
  ``marker_tolerance_m`` is re-fitted (Kabsch) with every pair of labels exchanged; when one exchange fits,
  it is reported as a swap and the pose is re-solved from the relabelled markers (Motive's own pose of that
  frame was solved with the wrong labels). Frames that no relabelling explains are outliers.
- Outlier: a pose more than ``outlier_position_m`` / ``outlier_rotation_rad`` from the median of its
  neighbours (+-3 frames) is dropped and treated as a gap.
- Gap: frames without a pose (Motive's empty cells, dropped outliers): filled by linear interpolation of the
  position and slerp of the rotation when no longer than ``max_gap_s``.
"""

from __future__ import annotations

import itertools
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from dpaftg_ctrl.mocap.calibration import TrackChecks
from dpaftg_ctrl.mocap.motive import RigidBodyTrack

__all__ = [
    "CleanTrack",
    "TrackFault",
    "clean_track",
    "interpolate_poses",
    "kabsch",
    "matrix_to_quat",
    "quat_to_matrix",
    "rotation_angle",
]


@dataclass(frozen=True)
class TrackFault:
    kind: str  # "gap" | "marker_swap" | "outlier" | "marker_outlier"
    body: str
    t_start: float
    t_end: float
    frames: int
    action: str  # "interpolated" | "re-solved" | "dropped" | "refused"
    detail: str = ""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def __str__(self) -> str:
        span = f"t={self.t_start:.3f}" if self.frames == 1 else f"t={self.t_start:.3f}-{self.t_end:.3f} s"
        extra = f" ({self.detail})" if self.detail else ""
        return f"{self.body}: {self.kind} at {span}, {self.frames} frame(s), {self.action}{extra}"


@dataclass
class CleanTrack:
    body: str
    t: np.ndarray  # (N,) MoCap time
    position: np.ndarray  # (N, 3)
    quat_xyzw: np.ndarray  # (N, 4), sign-continuous
    faults: list[TrackFault]
    refused: TrackFault | None


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) x, y, z, w -> (..., 3, 3)."""
    x, y, z, w = np.moveaxis(np.asarray(q, dtype=np.float64), -1, 0)
    out = np.empty((*x.shape, 3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - z * w)
    out[..., 0, 2] = 2 * (x * z + y * w)
    out[..., 1, 0] = 2 * (x * y + z * w)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - x * w)
    out[..., 2, 0] = 2 * (x * z - y * w)
    out[..., 2, 1] = 2 * (y * z + x * w)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """(3, 3) -> x, y, z, w (w >= 0)."""
    import pinocchio as pin

    q = pin.Quaternion(np.asarray(r, dtype=np.float64))
    out = np.array([q.x, q.y, q.z, q.w])
    return out if out[3] >= 0 else -out


def rotation_angle(r: np.ndarray) -> np.ndarray:
    """Angle (rad) of rotation matrices (..., 3, 3)."""
    tr = np.trace(r, axis1=-2, axis2=-1)
    return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))


def kabsch(local: np.ndarray, world: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """R, p minimising sum |R local_i + p - world_i|^2; returns (R, p, rms residual)."""
    cl, cw = local.mean(axis=0), world.mean(axis=0)
    h = (local - cl).T @ (world - cw)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    rot = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    p = cw - rot @ cl
    res = world - (local @ rot.T + p)
    return rot, p, float(np.sqrt(np.mean(np.sum(res * res, axis=1))))


def _continuous(quat: np.ndarray) -> np.ndarray:
    out = quat.copy()
    prev = None
    for k in range(len(out)):
        if not np.all(np.isfinite(out[k])):
            continue
        if prev is not None and np.dot(out[k], prev) < 0:
            out[k] = -out[k]
        prev = out[k]
    return out


def _slerp(q0: np.ndarray, q1: np.ndarray, u: np.ndarray) -> np.ndarray:
    dot = float(np.clip(np.dot(q0, q1), -1.0, 1.0))
    if dot < 0:
        q1, dot = -q1, -dot
    if dot > 0.9995:
        out = q0[None] + u[:, None] * (q1 - q0)[None]
    else:
        theta = np.arccos(dot)
        out = (np.sin((1 - u) * theta)[:, None] * q0 + np.sin(u * theta)[:, None] * q1) / np.sin(theta)
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def interpolate_poses(t: np.ndarray, position: np.ndarray, quat: np.ndarray, t_query: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Poses at ``t_query`` (inside [t[0], t[-1]]) by linear position and slerp rotation; inputs all valid."""
    idx = np.clip(np.searchsorted(t, t_query, side="right") - 1, 0, len(t) - 2)
    u = np.clip((t_query - t[idx]) / (t[idx + 1] - t[idx]), 0.0, 1.0)
    pos = position[idx] + u[:, None] * (position[idx + 1] - position[idx])
    qs = np.empty((len(t_query), 4))
    for k, (i, uk) in enumerate(zip(idx, u, strict=True)):
        qs[k] = _slerp(quat[i], quat[i + 1], np.array([uk]))[0]
    return pos, qs


def _spans(mask: np.ndarray) -> list[tuple[int, int]]:
    """Inclusive index spans where ``mask`` is true."""
    out: list[tuple[int, int]] = []
    k = 0
    n = len(mask)
    while k < n:
        if mask[k]:
            j = k
            while j + 1 < n and mask[j + 1]:
                j += 1
            out.append((k, j))
            k = j + 1
        else:
            k += 1
    return out


def _marker_pass(track: RigidBodyTrack, t: np.ndarray, *, pos: np.ndarray, rot: np.ndarray, valid: np.ndarray,
                 checks: TrackChecks, faults: list[TrackFault]) -> np.ndarray:
    """Re-solve swapped-label frames in place; returns the frames to drop (unexplained marker faults)."""
    labels = sorted(track.markers)
    drop = np.zeros(len(t), dtype=bool)
    if len(labels) < 3:
        return drop
    m = np.stack([track.markers[k] for k in labels], axis=1)  # (N, M, 3)
    seen = np.all(np.isfinite(m), axis=(1, 2)) & valid
    if seen.sum() < 3:
        return drop
    local_all = np.einsum("nji,nmj->nmi", rot[seen], m[seen] - pos[seen, None, :])  # R^T (m - p)
    layout = np.median(local_all, axis=0)  # (M, 3)
    pred = np.einsum("nij,mj->nmi", rot, layout) + pos[:, None, :]
    err = np.linalg.norm(m - pred, axis=2).max(axis=1)
    bad = seen & (err > checks.marker_tolerance_m)
    swap_of = np.full(len(t), -1)
    pairs = list(itertools.combinations(range(len(labels)), 2))
    resolved = np.zeros(len(t), dtype=bool)
    for k in np.flatnonzero(bad):
        r_k, p_k, rms = kabsch(layout, m[k])
        if rms < checks.marker_tolerance_m:  # the labels are right, Motive's pose of this frame is not
            rot[k], pos[k] = r_k, p_k
            resolved[k] = True
            continue
        best = None
        for pi, (a, b) in enumerate(pairs):
            order = list(range(len(labels)))
            order[a], order[b] = b, a
            r_k, p_k, rms = kabsch(layout[order], m[k])
            if rms < checks.marker_tolerance_m and (best is None or rms < best[0]):
                best = (rms, pi, r_k, p_k)
        if best is None:
            drop[k] = True
        else:
            _, pi, r_k, p_k = best
            swap_of[k] = pi
            rot[k], pos[k] = r_k, p_k
    for a, b in _spans(swap_of >= 0):
        kinds = sorted({int(swap_of[k]) for k in range(a, b + 1)})
        names = ", ".join(f"{labels[pairs[i][0]]}<->{labels[pairs[i][1]]}" for i in kinds)
        faults.append(TrackFault("marker_swap", track.name, float(t[a]), float(t[b]), b - a + 1, "re-solved",
                                 f"labels {names}; pose re-solved from the relabelled markers"))
    for a, b in _spans(resolved):
        faults.append(TrackFault("outlier", track.name, float(t[a]), float(t[b]), b - a + 1, "re-solved",
                                 "Motive's pose off its own markers; pose re-solved from the markers"))
    for a, b in _spans(drop):
        faults.append(TrackFault("marker_outlier", track.name, float(t[a]), float(t[b]), b - a + 1, "dropped",
                                 f"markers off the body layout by up to {1000 * err[a:b + 1].max():.1f} mm"))
    return drop


def clean_track(track: RigidBodyTrack, t: np.ndarray, checks: TrackChecks) -> CleanTrack:
    """Detect and repair (or refuse) the faults of one rigid body's track; see the module docstring."""
    n = len(t)
    pos = track.position.copy()
    quat = _continuous(track.quat_xyzw)
    valid = track.valid()
    faults: list[TrackFault] = []
    rot = np.full((n, 3, 3), np.nan)
    rot[valid] = quat_to_matrix(quat[valid])
    drop = _marker_pass(track, t, pos=pos, rot=rot, valid=valid, checks=checks, faults=faults)
    for k in np.flatnonzero(valid):
        quat[k] = matrix_to_quat(rot[k])
    quat = _continuous(np.where(valid[:, None], quat, np.nan))
    valid &= ~drop
    # outliers against the median of the neighbours (+-3 frames, valid ones only)
    out = np.zeros(n, dtype=bool)
    half = 3
    for k in np.flatnonzero(valid):
        lo, hi = max(0, k - half), min(n, k + half + 1)
        nb = [j for j in range(lo, hi) if j != k and valid[j]]
        if len(nb) < 2:
            continue
        med_p = np.median(pos[nb], axis=0)
        med_q = np.median(quat[nb], axis=0)
        med_q /= np.linalg.norm(med_q)
        dp = np.linalg.norm(pos[k] - med_p)
        dr = 2 * np.arccos(min(1.0, abs(float(np.dot(med_q, quat[k])))))
        if dp > checks.outlier_position_m or dr > checks.outlier_rotation_rad:
            out[k] = True
    for a, b in _spans(out):
        faults.append(TrackFault("outlier", track.name, float(t[a]), float(t[b]), b - a + 1, "dropped",
                                 "pose jumps from its neighbours' median"))
    valid &= ~out
    refused: TrackFault | None = None
    if valid.sum() < 2:
        refused = TrackFault("gap", track.name, float(t[0]), float(t[-1]), n, "refused", "body never tracked")
        return CleanTrack(track.name, t, pos, quat, faults, refused)
    first, last = int(np.flatnonzero(valid)[0]), int(np.flatnonzero(valid)[-1])
    for a, b in _spans(~valid):
        t0 = t[a - 1] if a > 0 else t[a]
        t1 = t[b + 1] if b + 1 < n else t[b]
        length = float(t1 - t0)
        at_edge = a <= first or b >= last
        if at_edge:
            faults.append(TrackFault("gap", track.name, float(t[a]), float(t[b]), b - a + 1, "trimmed",
                                     "at the start or end of the take"))
        elif length > checks.max_gap_s:
            fault = TrackFault("gap", track.name, float(t[a]), float(t[b]), b - a + 1, "refused",
                               f"lost for {length:.3f} s > max_gap_s {checks.max_gap_s} s")
            faults.append(fault)
            refused = refused or fault
        else:
            faults.append(TrackFault("gap", track.name, float(t[a]), float(t[b]), b - a + 1, "interpolated",
                                     f"{length:.3f} s"))
    keep = np.arange(first, last + 1)
    ok = valid[keep]
    tk = t[keep]
    p_ok, q_ok = pos[keep][ok], quat[keep][ok]
    p_all, q_all = interpolate_poses(tk[ok], p_ok, q_ok, tk)
    q_all = _continuous(q_all)
    if checks.smoothing_hz is not None and len(tk) > 3:
        p_all, q_all = smooth_poses(tk, p_all, q_all, checks.smoothing_hz)
    return CleanTrack(track.name, tk, p_all, q_all, faults, refused)


def smooth_poses(t: np.ndarray, pos: np.ndarray, quat: np.ndarray, cutoff_hz: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Zero-phase Gaussian low-pass (-3 dB at ``cutoff_hz``) of positions and sign-continuous quaternions
    (renormalised; exact enough for the few-degree spread inside one kernel)."""
    dt = float(np.median(np.diff(t)))
    sigma = 0.1325 / cutoff_hz / dt  # in frames
    if sigma < 0.3:
        return pos, quat
    half = int(np.ceil(3 * sigma))
    x = np.arange(-half, half + 1)
    kernel = np.exp(-0.5 * (x / sigma) ** 2)
    kernel /= kernel.sum()

    def filt(a: np.ndarray) -> np.ndarray:
        padded = np.concatenate([2 * a[:1] - a[half:0:-1], a, 2 * a[-1:] - a[-2:-half - 2:-1]], axis=0)
        return np.stack([np.convolve(padded[:, j], kernel, mode="valid") for j in range(a.shape[1])], axis=1)

    if len(t) <= half + 1:
        return pos, quat
    q = filt(quat)
    return filt(pos), q / np.linalg.norm(q, axis=1, keepdims=True)
