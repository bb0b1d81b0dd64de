"""flypend.harness.live."""
