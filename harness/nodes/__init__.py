"""flypend.harness.nodes."""
