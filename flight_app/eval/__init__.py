"""Evaluation: task suites, the closed-loop evaluator and the runner over many episodes (the
navigation metrics themselves are the pure core `flight_app.metrics`)."""
