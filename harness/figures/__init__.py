"""flypend.harness.figures."""
