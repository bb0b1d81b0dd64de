"""flypend.harness.cli."""
