"""flypend.harness.cosim."""
