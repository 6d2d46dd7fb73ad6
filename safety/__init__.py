"""Safety shield: QP safety filter over joint-velocity commands, its limit classes, the safety monitor."""
