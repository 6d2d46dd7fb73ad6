"""Write dpaftg_ctrl/robot_model/iiwa7.urdf from KUKA's published LBR iiwa 7 R800 figures.

Kinematics: d1 = 0.34, d3 = 0.40, d5 = 0.40, d7 = 0.126 m (A6 axis to flange); the A7 joint frame sits
0.035 m before the flange. Axes z, y, z, -y, z, y, z. Limits from the data sheet. Inertias are plausible
cylinder approximations of each link (masses summing to the ~22 kg of the arm), not identified values.
Run: python tools/make_iiwa7_urdf.py
"""
from __future__ import annotations

import math
from pathlib import Path

DEG = math.pi / 180
POS = [170, 120, 170, 120, 170, 120, 175]
VEL = [98, 98, 100, 130, 140, 180, 180]
TAU = [176, 176, 110, 110, 110, 40, 40]
AXES = ["0 0 1", "0 1 0", "0 0 1", "0 -1 0", "0 0 1", "0 1 0", "0 0 1"]
# joint origin offsets along z of the parent link: A1 at 0.1575, A2 at 0.34, A3 at 0.54, A4 at 0.74,
# A5 at 0.94, A6 at 1.14, A7 at 1.231, flange at 1.266
OFFSETS = [0.1575, 0.1825, 0.20, 0.20, 0.20, 0.20, 0.091]
MASSES = [3.4, 3.4, 3.0, 2.7, 1.7, 1.8, 0.3]
LENGTHS = [0.1825, 0.20, 0.20, 0.20, 0.20, 0.091, 0.035]
RADII = [0.07, 0.07, 0.065, 0.065, 0.06, 0.055, 0.045]


def inertial(m: float, r: float, h: float, cz: float) -> str:
    ixx = m * (3 * r * r + h * h) / 12
    izz = m * r * r / 2
    return (f'    <inertial><origin xyz="0 0 {cz:.6f}" rpy="0 0 0"/><mass value="{m}"/>'
            f'<inertia ixx="{ixx:.6f}" ixy="0" ixz="0" iyy="{ixx:.6f}" iyz="0" izz="{izz:.6f}"/></inertial>\n')


def visual(r: float, h: float, cz: float) -> str:
    geo = f'<geometry><cylinder radius="{r}" length="{h}"/></geometry>'
    return (f'    <visual><origin xyz="0 0 {cz:.6f}"/>{geo}<material name="kuka_orange"/></visual>\n'
            f'    <collision><origin xyz="0 0 {cz:.6f}"/>{geo}</collision>\n')


def tiny(name: str) -> str:
    return (f'  <link name="{name}">\n    <inertial><mass value="0.001"/>'
            '<inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/></inertial>\n  </link>\n')


def fixed(name: str, parent: str, child: str, xyz: str, rpy: str = "0 0 0") -> str:
    return (f'  <joint name="{name}" type="fixed"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{xyz}" rpy="{rpy}"/></joint>\n')


def main() -> None:
    out = ['<?xml version="1.0"?>\n',
           '<!-- KUKA LBR iiwa 7 R800, written by tools/make_iiwa7_urdf.py from published figures. -->\n',
           '<robot name="iiwa7">\n  <material name="kuka_orange"><color rgba="1.0 0.45 0.0 1.0"/></material>\n',
           '  <link name="iiwa_link_0">\n', inertial(5.0, 0.09, 0.1575, 0.07875), visual(0.09, 0.1575, 0.07875),
           '  </link>\n']
    parent = "iiwa_link_0"
    for i in range(7):
        child = f"iiwa_link_{i + 1}"
        h = LENGTHS[i]
        out.append(f'  <joint name="iiwa_joint_{i + 1}" type="revolute">\n'
                   f'    <parent link="{parent}"/><child link="{child}"/>\n'
                   f'    <origin xyz="0 0 {OFFSETS[i]}" rpy="0 0 0"/><axis xyz="{AXES[i]}"/>\n'
                   f'    <limit lower="{-POS[i] * DEG:.10f}" upper="{POS[i] * DEG:.10f}" '
                   f'effort="{TAU[i]}" velocity="{VEL[i] * DEG:.10f}"/>\n  </joint>\n')
        out.append(f'  <link name="{child}">\n{inertial(MASSES[i], RADII[i], h, h / 2)}{visual(RADII[i], h, h / 2)}'
                   '  </link>\n')
        parent = child
    # flange and tool frames (massless frames get a negligible inertia for simulators that need one)
    out.append(fixed("iiwa_joint_flange", "iiwa_link_7", "iiwa_flange", "0 0 0.035"))
    out.append(tiny("iiwa_flange"))
    # chisel arm: ATI Axia80 (25.4 mm) plus adapter -> sensor frame 30 mm above the flange
    out.append(fixed("ft_sensor_joint", "iiwa_flange", "ft_sensor", "0 0 0.03"))
    out.append(tiny("ft_sensor"))
    # cranked chisel: shaft 45 deg off the flange axis, 40 mm collar then 120 mm shaft; z along the shaft
    s = math.sin(45 * DEG)
    out.append(fixed("chisel_tip_joint", "ft_sensor", "chisel_tip",
                     f"{0.12 * s:.6f} 0 {0.04 + 0.12 * s:.6f}", f"0 {45 * DEG:.10f} 0"))
    out.append(tiny("chisel_tip"))
    # gripper arm: UMI-style parallel gripper, TCP between the finger tips 170 mm from the flange
    out.append(fixed("gripper_tcp_joint", "iiwa_flange", "gripper_tcp", "0 0 0.17"))
    out.append(tiny("gripper_tcp"))
    out.append("</robot>\n")
    path = Path(__file__).resolve().parents[1] / "dpaftg_ctrl/robot_model/iiwa7.urdf"
    path.write_text("".join(out))
    print(path)


if __name__ == "__main__":
    main()
