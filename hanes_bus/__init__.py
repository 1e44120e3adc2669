"""HANES transport layer: keys, codec, sessions and fault injection.

This package knows nothing about control; ``hanes_agents`` builds on it, never the
other way round.
"""
