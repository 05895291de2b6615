"""Evaluation: navigation metrics (pure) and, later, the closed-loop evaluator."""
