"""Demonstrations from motion capture: Motive CSV tracks, calibration, track checks and the import into episodes.

See docs/mocap.md. The differential IK lives with the robot model (``dpaftg_ctrl.robot_model.ik``).
"""

from dpaftg_ctrl.mocap.calibration import MocapCalibration, load_calibration, parse_calibration
from dpaftg_ctrl.mocap.motive import MotiveFormatError, MotiveTake, RigidBodyTrack, read_motive_csv, write_motive_csv

__all__ = ["MocapCalibration", "MotiveFormatError", "MotiveTake", "RigidBodyTrack", "load_calibration",
           "parse_calibration", "read_motive_csv", "write_motive_csv"]
