"""Frame sources: RealSense live and playback, and the simulated camera; one Frame type."""
