"""The shared runtime: bus, codec, service base, store, config, errors, router, robot model."""
