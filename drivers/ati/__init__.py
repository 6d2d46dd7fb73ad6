"""ATI Axia / Net F/T force-torque sensor over RDT (UDP): driver, codec and emulator."""
