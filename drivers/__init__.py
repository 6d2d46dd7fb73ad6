"""Device drivers behind the four interfaces of ``dpaftg_ctrl.devices``; installed as ``dpaftg_ctrl.drivers``.

Sub-packages: ``sim`` (PyBullet world and simulated devices), ``fri`` (KUKA iiwa over FRI), ``ati`` (ATI
Axia / Net F/T over RDT), ``realsense`` (Intel RealSense), ``can_gripper`` (ODrive CANSimple gripper). Each
has a light ``config`` module (pydantic only) that the registry imports to validate cell files; the heavy
dependencies are imported only by the device modules.
"""
