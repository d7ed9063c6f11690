"""Sensors of the embedded world at 10 Hz: CAN, GPS and the front camera."""
