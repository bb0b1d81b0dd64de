"""flypend.harness.sweeps."""
