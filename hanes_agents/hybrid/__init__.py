"""Hybrid core: flow/jump sets composed hierarchically, the jump map and the jump decision."""
