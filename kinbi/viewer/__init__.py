"""Browser viewer (viser): scene mirror, overlays, GUI, teleoperation (see docs/viewer.md)."""
