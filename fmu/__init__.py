"""flypend.fmu."""
