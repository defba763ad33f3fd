"""Talking to the autopilot: MAVLink transports, the sans-I/O session (PX4 or ArduPilot dialect),
who is in charge, and the vehicle the flights fly."""
