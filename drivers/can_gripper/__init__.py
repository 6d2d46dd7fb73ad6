"""Parallel gripper driven by an ODrive over CAN (CANSimple protocol): driver and emulator."""
