"""``dpaftg view --recording STORE --save FILE.rrd``: a simulated episode in Rerun, read back with Rerun's own
reader (``rerun.chunk.RrdReader``): the arms from the project URDF at the measured joints, the chisel wrench
at the sensor frame, the four cameras, the native-rate series, the plan, the shield and the events."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rerun", reason="the 'rerun' extra is not installed")
pytest.importorskip("pybullet", reason="the 'sim' extra is not installed")

from rerun.chunk import RrdReader

from dpaftg_ctrl.cli import main
from dpaftg_ctrl.recording import EpisodeStore

ROOT = Path(__file__).resolve().parents[1]
CELL = str(ROOT / "configs/cells/sim_pair.yaml")
ROBOTS = ("chisel_arm", "gripper_arm")
CAMERAS = ("global_left", "global_right", "chisel_wrist", "gripper_wrist")


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """Two simulated episodes of the expert: 2 s with all cameras, and one stopped by a tracking error."""
    from dpaftg_ctrl.runtime.session import SimSession

    path = tmp_path_factory.mktemp("rerun") / "demos.zarr"
    st = EpisodeStore(path, mode="a")
    for overrides, duration in (((), 2.0), (("safety.tracking_error_limit=0.01",), 1.0)):
        session = SimSession(CELL, "expert", "square", {"cameras": True}, overrides=overrides)
        try:
            session.run(0, duration, recorder=st.create_episode({"shape": "square", "seed": 0}))
        finally:
            session.close()
    return path


def _read(path: Path) -> dict[str, list]:
    """Entity path -> its chunks' record batches (Rerun's reader, no viewer)."""
    out: dict[str, list] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        out.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    return out


def _column(batches: list, name: str) -> list:
    import pyarrow as pa

    def values(col):  # the time index is a duration: read it as integer nanoseconds
        return (col.cast(pa.int64()) if pa.types.is_duration(col.type) else col).to_pylist()

    return [v for b in batches if name in b.schema.names for v in values(b.column(name))]


def _rows(batches: list, name: str) -> int:
    return len(_column(batches, name))


def test_a_saved_recording_holds_the_cell_and_its_streams(store, tmp_path, capsys):
    rrd = tmp_path / "episode.rrd"
    st = EpisodeStore(store, mode="r")
    name = st.episodes()[0]
    assert main(["view", "--recording", str(store), "--episode", name, "--save", str(rrd), "--cell", CELL]) == 0
    assert str(rrd) in capsys.readouterr().out
    ep = st.read(name)
    ctrl = ep["control"]
    n = len(ctrl["t"])
    e = _read(rrd)

    # both arms from the project URDF (Rerun's URDF loader), placed at their base poses, posed at measured q
    for k, robot in enumerate(ROBOTS):
        links = [p for p in e if p.startswith(f"/world/{robot}/iiwa7/visual_geometries/")]
        assert len(links) >= 8, sorted(e)
        assert _column(e[f"/world/{robot}/base"], "Transform3D:child_frame") == [[f"{robot}/iiwa_link_0"]]
        for j in range(7):
            batches = e[f"/world/{robot}/joints/iiwa_joint_{j + 1}"]
            quats = np.array([row[0] for row in _column(batches, "Transform3D:quaternion")])
            assert len(quats) == n
            angle = 2 * np.arctan2(np.linalg.norm(quats[:, :3], axis=1), quats[:, 3])
            np.testing.assert_allclose(angle, np.abs(ctrl["q"][:, 7 * k + j]), atol=1e-5)
    assert "/tf_static" in e

    # the chisel wrench: an arrow pair in the sensor frame each tick; the series at the sensor's native rate
    arrows = e["/world/chisel_arm/wrench/chisel_ft"]
    assert _column(arrows, "CoordinateFrame:frame") == [["chisel_arm/ft_sensor"]]
    vectors = _column(arrows, "Arrows3D:vectors")
    assert len(vectors) == n
    np.testing.assert_allclose(np.array([v[0] for v in vectors]), ctrl["wrench"][:, :3] * 0.01, atol=1e-6)
    native = ep["wrench/chisel_ft"]
    assert len(native["t"]) > 10 * n  # 1020 Hz against 60 Hz
    fx = np.array([v[0] for v in _column(e["/plots/wrench/chisel_ft/fx"], "Scalars:scalars")])
    np.testing.assert_allclose(fx, native["force"][:, 0])
    np.testing.assert_allclose(_column(e["/plots/wrench/chisel_ft/fx"], "time"),
                               (native["t"] * 1e9).round().astype(np.int64), atol=1)

    # the four cameras, each frame the planner read
    for cam in CAMERAS:
        frames = ep[f"camera/{cam}"]
        assert _rows(e[f"/cameras/{cam}"], "Image:buffer") == len(frames["t"]) >= 5
        buf = _column(e[f"/cameras/{cam}"], "Image:buffer")[0][0]
        assert len(buf) == frames["color"][0].size

    # joint series at the control rate, plan, shield
    assert _rows(e["/plots/q/chisel_arm/iiwa_joint_4"], "Scalars:scalars") == n
    assert _rows(e["/planner/skill"], "Scalars:scalars") == len(ep["plan"]["t"]) >= 5
    ages = np.array([v[0] for v in _column(e["/planner/plan_age"], "Scalars:scalars")])
    assert len(ages) >= n - 12 and ages.min() >= 0 and ages.max() < 0.6  # within the cell's plan_timeout
    for robot in ROBOTS:
        change = np.array([v[0] for v in _column(e[f"/shield/change/{robot}"], "Scalars:scalars")])
        assert len(change) == n and change.min() >= 0
    assert _rows(e["/shield/active_rows"], "Scalars:scalars") == n
    texts = [t[0] for t in _column(e["/events"], "TextLog:text")]
    assert texts[0].startswith(f"episode {name}: cell sim_pair, policy expert") and "ran to its time limit" in texts[-1]


def test_safety_events_are_a_text_log(store, tmp_path):
    rrd = tmp_path / "stopped.rrd"
    st = EpisodeStore(store, mode="r")
    name = st.episodes()[1]
    events = st.read(name).attrs["events"]
    assert any(ev["kind"] == "tracking_error" for ev in events)
    assert main(["view", "--recording", str(store), "--episode", name, "--save", str(rrd)]) == 0
    log = _read(rrd)["/events"]
    texts = [t[0] for t in _column(log, "TextLog:text")]
    levels = [lv[0] for lv in _column(log, "TextLog:level")]
    stops = [i for i, t in enumerate(texts) if t.startswith("tracking_error safety_monitor:")]
    assert stops and all(levels[i] == "ERROR" for i in stops)
    assert "aborted: tracking_error" in texts[-1]


def test_without_rerun_the_view_says_which_extra(monkeypatch, store, capsys):
    import builtins

    real = builtins.__import__

    def no_rerun(name, globals=None, locals=None, fromlist=(), level=0):
        if name == "rerun" or name.startswith("rerun.") or "rerun_view" in (fromlist or ()):
            raise ImportError(f"No module named {name!r}")
        return real(name, globals, locals, fromlist, level)

    monkeypatch.setattr(builtins, "__import__", no_rerun)
    import sys

    monkeypatch.delitem(sys.modules, "dpaftg_ctrl.runtime.rerun_view", raising=False)
    assert main(["view", "--recording", str(store), "--save", str(store.parent / "never.rrd")]) == 2
    assert re.search(r"rerun-sdk .*\.\[rerun\]", capsys.readouterr().err)
    assert not (store.parent / "never.rrd").exists()


def test_live_telemetry_from_the_bus_is_saved(tmp_path):
    """``dpaftg view --cell C --rerun --save F``: a control node's telemetry over zenoh (TCP loopback)."""
    import threading
    import time

    from dpaftg_ctrl.bus.keys import Keys
    from dpaftg_ctrl.bus.session import free_tcp_endpoint, open_session
    from dpaftg_ctrl.bus.telemetry import ControlTelemetry
    from dpaftg_ctrl.config import load_cell_config
    from dpaftg_ctrl.runtime.rerun_view import LiveView
    from dpaftg_ctrl.runtime.tick import TickInfo
    from dpaftg_ctrl.types import (
        FastObservation,
        GripperState,
        JointState,
        SafetyEvent,
        SafetyEventKind,
        Severity,
        Wrench,
    )

    cfg = load_cell_config(CELL)
    endpoint = free_tcp_endpoint()
    session = open_session(cfg.bus, listen=(endpoint,), connect=())
    telemetry = ControlTelemetry(session, Keys(cfg.bus.key_prefix, cfg.name), list(ROBOTS), ["chisel_ft"], ["gripper"])
    rrd = tmp_path / "live.rrd"
    stop = threading.Event()
    live = LiveView(cfg, str(rrd))
    viewer = threading.Thread(target=live.run, args=([endpoint], 60.0, stop), daemon=True)
    viewer.start()
    sent = []
    try:
        time.sleep(0.8)  # the viewer's session connects and subscribes
        for k in range(120):
            t = k / 60
            q = np.full(7, 0.01 * k)
            js = JointState(t, q, np.zeros(7))
            obs = FastObservation(t, {r: js for r in ROBOTS},
                                  {"chisel_ft": Wrench(t, np.array([1.0, 2.0, 3.0 + k]), np.zeros(3))},
                                  {"gripper": GripperState(t, 0.08)})
            telemetry.publish_tick(TickInfo(k, t, obs, None, {r: np.zeros(7) for r in ROBOTS}, None,
                                            filter_active=k % 2 == 0))
            sent.append(t)
            time.sleep(0.01)
        telemetry.publish_event(SafetyEvent(2.0, SafetyEventKind.FORCE_ABORT, Severity.STOP, "safety_monitor",
                                            "|F| 61.0 N above 60.0 N"))
        assert telemetry.flush(5.0)
        deadline = time.monotonic() + 20.0
        while live.counts["events"] == 0 and time.monotonic() < deadline:  # the event crosses the bus
            time.sleep(0.05)
    finally:
        stop.set()
        viewer.join(10.0)
        telemetry.close()
        session.close()
    assert not viewer.is_alive()
    e = _read(rrd)
    quats = _column(e["/world/chisel_arm/joints/iiwa_joint_2"], "Transform3D:quaternion")
    assert len(quats) >= 10  # the first ticks may precede the subscription (a loaded machine: seconds)
    fz = [v[0] for v in _column(e["/plots/wrench/chisel_ft/fz"], "Scalars:scalars")]
    stamps = np.array(_column(e["/plots/wrench/chisel_ft/fz"], "time")) / 1e9
    assert len(fz) >= 10 and np.allclose(fz, 3.0 + np.round(stamps * 60))  # each sample at its own stamp
    assert _rows(e["/world/chisel_arm/wrench/chisel_ft"], "Arrows3D:vectors") == len(fz)
    assert _rows(e["/planner/plan_age"], "Scalars:scalars") >= 10
    active = [v[0] for v in _column(e["/shield/active"], "Scalars:scalars")]
    assert set(active) == {0.0, 1.0}
    assert "/events" in e, sorted(p for p in e if "geometries" not in p)
    texts = _column(e["/events"], "TextLog:text")
    assert [t[0] for t in texts] == ["force_abort safety_monitor: |F| 61.0 N above 60.0 N"]
    assert _column(e["/events"], "TextLog:level") == [["ERROR"]]
