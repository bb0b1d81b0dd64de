"""flypend.harness.core."""
