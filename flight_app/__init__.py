"""flight-app: plain-language navigation for a PX4 drone (STMR map + LLM planner behind a safety gate)."""

__version__ = "0.1.0"
