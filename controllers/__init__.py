"""flypend.controllers."""
