"""Simulated cell: PyBullet world, magnet-bond workpiece, simulated devices."""
