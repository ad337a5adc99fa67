"""Evaluation material product code reaches by name: the seeded random demonstrations."""
