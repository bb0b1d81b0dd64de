"""flypend.link."""
