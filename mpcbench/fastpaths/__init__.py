"""Fast alternatives to the dense closed-form step (same problem, other algorithms)."""
