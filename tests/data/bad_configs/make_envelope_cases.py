"""Run from the repository root: .venv/bin/python tests/data/bad_configs/make_envelope_cases.py

Writes the envelope's malformed cell files (run once; the files are committed). Each case names, a priori,
the key path and words of the fault it must raise; the script checks that and writes the line it found."""
import sys
from pathlib import Path

from dpaftg_ctrl.config import ConfigError, load_cell_config
from dpaftg_ctrl.config.errors import format_path

S = Path("configs/cells/sim_pair.yaml").read_text()
L = Path("configs/cells/lab_iiwa_pair.yaml").read_text()
LAB_SAFETY = L[L.index("safety:\n"):L.index("bus:\n")]
GRIP = L[L.index("grippers:\n") + len("grippers:\n"):L.index("safety:\n")]
FT = L[L.index("force_sensors:\n") + len("force_sensors:\n"):L.index("cameras:\n")]


def sub(text, old, new, count=1):
    assert old in text, old
    return text.replace(old, new, count)


CASES = [
    ("rate_huge", S, [("control_hz: 60", "control_hz: 1.0e300")], "rates.control_hz", "less than or equal"),
    ("rate_tiny", S, [("control_hz: 60", "control_hz: 1.0e-300")], "rates.control_hz", "greater than or equal"),
    ("rate_yes", S, [("control_hz: 60", "control_hz: yes")], "rates.control_hz", "YAML 1.1 boolean"),
    ("rate_true", S, [("control_hz: 60", "control_hz: true")], "rates.control_hz", "a boolean where"),
    ("accel_1e5", S, [("acceleration_limit: 10.0", "acceleration_limit: 1.0e5")], "safety.acceleration_limit",
     "less than or equal"),
    ("accel_beyond_datasheet", S, [("acceleration_limit: 10.0", "acceleration_limit: 50.0")],
     "safety.acceleration_limit", "exceeds the KUKA"),
    ("accel_one_joint", S, [("acceleration_limit: 10.0", "acceleration_limit: [10, 10, 10, 10, 10, 10, 30]")],
     "safety.acceleration_limit[6]", "exceeds the KUKA"),
    ("accel_step_beyond_speed", S, [("control_hz: 60", "control_hz: 10"),
                                    ("acceleration_limit: 10.0", "acceleration_limit: 20.0"),
                                    ("physics_hz: 1020", "physics_hz: 1000")],
     "safety.acceleration_limit", "in one 100 ms tick"),
    ("velocity_fraction_above_1", S, [("velocity_fraction: 0.8", "velocity_fraction: 1.5")],
     "safety.velocity_fraction", "less than or equal"),
    ("velocity_fraction_zero", S, [("velocity_fraction: 0.8", "velocity_fraction: 0")],
     "safety.velocity_fraction", "greater than"),
    ("force_activation_above_limit", S, [("force_limit: 35.0", "force_limit: 35.0\n  force_activation: 40.0")],
     "safety", "must be ordered"),
    ("force_abort_huge", S, [("force_abort: 60.0", "force_abort: 1000.0")], "safety.force_abort",
     "less than or equal"),
    ("force_limit_inf", S, [("force_limit: 35.0", "force_limit: .inf")], "safety.force_limit", "finite"),
    ("force_activation_negative", S, [("force_limit: 35.0", "force_limit: 35.0\n  force_activation: -1")],
     "safety.force_activation", "greater than or equal"),
    ("force_gain_huge", S, [("force_limit: 35.0", "force_limit: 35.0\n  force_barrier_gain: 10.0")],
     "safety.force_barrier_gain", "less than or equal"),
    ("force_filter_above_nyquist", S, [("force_limit: 35.0", "force_limit: 35.0\n  force_filter_hz: 600")],
     "safety.force_filter_hz", "above half the sample rate"),
    ("position_margin_huge", S, [("position_margin: 0.05", "position_margin: 2.5")], "safety.position_margin",
     "less than or equal"),
    ("limit_tolerance_huge", S, [("position_margin: 0.05", "position_margin: 0.05\n  limit_tolerance: 0.5")],
     "safety.limit_tolerance", "less than or equal"),
    ("slack_penalty_huge", S, [("force_abort: 60.0", "force_abort: 60.0\n  slack_penalty: 1.0e12")],
     "safety.slack_penalty", "less than or equal"),
    ("stale_joint_long", S, [("force_abort: 60.0", "force_abort: 60.0\n  stale_joint_s: 100")],
     "safety.stale_joint_s", "less than or equal"),
    ("stale_joint_below_period", S, [("force_abort: 60.0", "force_abort: 60.0\n  stale_joint_s: 0.001")],
     "safety.stale_joint_s", "shorter than one control period"),
    ("workspace_inf", S, [("max: [0.95, 0.45, 0.9]", "max: [.inf, 0.45, 0.9]")],
     "safety.workspace.chisel_arm.max[0]", "finite"),
    ("workspace_out_of_reach", S, [("chisel_arm: {min: [0.2, -0.6, 0.005], max: [0.95, 0.45, 0.9]}",
                                    "chisel_arm: {min: [3.0, 3.0, 3.0], max: [4.0, 4.0, 4.0]}")],
     "safety.workspace.chisel_arm", "beyond its reach"),
    ("workspace_too_big", S, [("chisel_arm: {min: [0.2, -0.6, 0.005], max: [0.95, 0.45, 0.9]}",
                               "chisel_arm: {min: [-4.9, -4.9, -4.9], max: [4.9, 4.9, 4.9]}")],
     "safety.workspace.chisel_arm", "larger than the reach"),
    ("workspace_far_coordinates", S, [("max: [0.95, 0.45, 0.9]", "max: [0.95, 0.45, 9.0e3]")],
     "safety.workspace.chisel_arm", "within +-5.0 m"),
    ("min_arm_distance_zero", S, [("min_arm_distance: 0.10", "min_arm_distance: 0.0")],
     "safety.min_arm_distance", "must be > 0"),
    ("solver_time_limit_long", S, [("force_abort: 60.0", "force_abort: 60.0\n  solver_time_limit_s: 0.5")],
     "safety.solver_time_limit_s", "longer than one control period"),
    ("tracking_error_huge", S, [("force_abort: 60.0", "force_abort: 60.0\n  tracking_error_limit: 3.0")],
     "safety.tracking_error_limit", "less than or equal"),
    ("distance_braking_huge", S, [("force_abort: 60.0", "force_abort: 60.0\n  distance_braking: 5")],
     "safety.distance_braking", "less than or equal"),
    ("acceleration_relax_huge", S, [("force_abort: 60.0", "force_abort: 60.0\n  acceleration_relax: 5")],
     "safety.acceleration_relax", "less than or equal"),
    ("command_weight_huge", S, [("force_abort: 60.0",
                                 "force_abort: 60.0\n  command_weights: [1, 1, 1, 1, 1, 1, 1.0e9]")],
     "safety.command_weights[6]", "less than or equal"),
    ("plan_timeout_sexagesimal", S, [("plan_timeout: 0.6", "plan_timeout: 1:30")], "runtime.plan_timeout",
     "sexagesimal"),
    ("plan_timeout_huge", S, [("plan_timeout: 0.6", "plan_timeout: 1000")], "runtime.plan_timeout",
     "less than or equal"),
    ("anchor_and_alias", S, [("initial_q: [0.0, 0.7, 0.0, -1.3, 0.0, 1.1, 0.0]\n  - name: gripper_arm",
                              "initial_q: &home [0.0, 0.7, 0.0, -1.3, 0.0, 1.1, 0.0]\n  - name: gripper_arm")],
     "<root>", "anchor &home refused"),
    ("deep_nesting", S, [("description: Simulated", "description: " + "[" * 60 + "]" * 60 + "\n# Simulated")],
     "<root>", "nested deeper"),
    ("octal_seed", S, [("seed: 0", "seed: 030")], "simulation.seed", "octal"),
    ("unknown_model", S, [("tool_frame: chisel_tip", "tool_frame: chisel_tip\n    model: iiwa14")],
     "robots[0].model", "no packaged URDF"),
    ("hardware_without_safety", L, [(LAB_SAFETY, "")], "safety", "explicit 'safety' section"),
    ("two_robots_one_fri_port", L, [("port: 30201", "port: 30200")], "robots[1].port", "FRI port already used"),
    ("fri_without_controller_host", L, [("    controller_host: 192.170.10.3\n", "")],
     "robots[1].controller_host", "needs its controller_host"),
    ("two_robots_one_controller", L, [("controller_host: 192.170.10.3", "controller_host: 192.170.10.2")],
     "robots[1].controller_host", "already used"),
    ("two_cameras_one_serial", L, [('serial: "000000000002"', 'serial: "000000000001"')], "cameras[1].serial",
     "camera serial already used"),
    ("two_sensors_one_host", L, [("cameras:\n", FT.replace("chisel_ft", "second_ft").replace(
        "robot: chisel_arm", "robot: gripper_arm") + "cameras:\n")], "force_sensors[1].host",
     "sensor host already used"),
    ("two_grippers_one_node_id", L, [("safety:\n", GRIP.replace("name: gripper\n", "name: gripper2\n") + "safety:\n")],
     "grippers[1].node_id", "CAN node id"),
    ("control_faster_than_fri", L, [("send_period_ms: 5", "send_period_ms: 50")], "rates.control_hz",
     "faster than robot 'chisel_arm'"),
    ("bus_listens_beyond_loopback", S, [("listen: [tcp/127.0.0.1:0]", "listen: [tcp/0.0.0.0:7447]")], "bus",
     "beyond loopback without TLS"),
    ("bus_tls_file_missing", S, [("listen: [tcp/127.0.0.1:0]", "listen: [tls/127.0.0.1:7447]\n  tls: "
                                  "{root_ca_certificate: /nonexistent/ca.pem}")], "bus.tls", "TLS files not found"),
    ("bus_tls_on_plain_tcp", S, [("listen: [tcp/127.0.0.1:0]", "listen: [tcp/127.0.0.1:0]\n  tls: "
                                  "{root_ca_certificate: configs/cells/sim_pair.yaml}")], "bus",
     "only plain endpoints"),
    ("bus_tls_endpoint_without_certificates", S, [("listen: [tcp/127.0.0.1:0]", "listen: [tls/192.168.1.5:7447]")],
     "bus", "need a tls block"),
    ("fri_port_octal", L, [("port: 30200", "port: 030200")], "robots[0].port", "octal"),
]

out = Path("tests/data/bad_configs")
for n, (name, base, subs, key, words) in enumerate(CASES, start=25):
    text = base
    for old, new in subs:
        text = sub(text, old, new)
    path = out / f"{n:02d}_{name}.yaml"
    path.write_text("# expect: 0 X X\n" + text)
    try:
        load_cell_config(path)
        sys.exit(f"{path}: accepted")
    except ConfigError as exc:
        hits = [f for f in exc.faults if format_path(f.path) == key and words in f.reason]
        if not hits:
            sys.exit(f"{path}: no fault at {key} with {words!r}:\n{exc}")
        path.write_text(f"# expect: {hits[0].line} {key} {words}\n" + text)
print(len(CASES), "written")
