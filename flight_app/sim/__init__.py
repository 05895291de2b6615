"""The built-in simulator: a simulated PX4 over MAVLink, an in-process kinematic vehicle, the
procedural world and its renderer, the simulated camera, and the scenarios flown in that world."""
