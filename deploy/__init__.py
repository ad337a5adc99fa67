"""Deployment: the stack topology (stack.toml) and its supervisor (compose.py)."""
