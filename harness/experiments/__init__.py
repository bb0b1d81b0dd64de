"""flypend.harness.experiments."""
