"""The zenoh bus: key scheme ``<prefix>/<cell>/...``, compact binary messages, sessions, telemetry, nodes."""
