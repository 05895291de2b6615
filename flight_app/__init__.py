"""flight-app: plain-language navigation for a PX4 drone (STMR map + LLM planner behind a safety gate)."""

import os

__version__ = "0.1.0"

# Before numpy loads (here and in every child process, which inherits it): OpenBLAS's worker thread
# spins between calls and took half a core of the app's process during a mission, for matrix
# products of 3x3 by N that one thread does as fast. An operator's setting wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
