"""Deployment: the stack topology (stack.toml) and its supervisor (the compose/ package)."""
