"""Flight execution: the runner that flies actions through the safety gate."""
