"""Planning: sub-goals, prompts, the LLM navigator, the built-in planners and the fake LLM server."""
