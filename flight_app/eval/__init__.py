"""Evaluation: task suites and the runner that flies them as whole missions, many episodes in worker
processes (the navigation metrics themselves are the pure core `flight_app.metrics`)."""
