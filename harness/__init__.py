"""flypend.harness."""
