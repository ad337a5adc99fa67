"""Support shared by the tests and the scripts/ tuning tools (never imported by the product)."""
