"""KUKA LBR iiwa over the Fast Robot Interface (FRI): client, wire codec and controller emulator."""
