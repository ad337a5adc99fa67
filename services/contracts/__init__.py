"""The contracts services and the orchestrator agree on: keys, state, demos, scene."""
