"""Environments: the MJX race car and its tracks (needs the `mjx` extra)."""
