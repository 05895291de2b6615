"""The built-in simulator: a simulated PX4 over MAVLink (and, later, the rendered world)."""
