"""The vehicle boundary: state snapshot, protocol, and the MAVSDK adapter."""
