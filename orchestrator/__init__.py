"""The scaffold orchestrator: the `scaffold` CLI now; the py_trees stages later."""
