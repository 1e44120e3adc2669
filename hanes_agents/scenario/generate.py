"""Generated scenarios: random graphs for tests, benchmarks and scaling studies."""

from __future__ import annotations

import numpy as np


def random_graph_scenario(N: int = 16, seed: int = 3, t_final: float = 4.0) -> str:
    """N agents with 2 states on a random graph with a spanning tree from leader 0."""
    rng = np.random.default_rng(seed)
    adj = np.zeros((N, N))
    for i in range(1, N):
        adj[i, rng.integers(0, i)] = 1.0  # a tree rooted at the leader
    for _ in range(N):
        i, j = int(rng.integers(1, N)), int(rng.integers(0, N))
        if i != j:
            adj[i, j] = round(float(rng.uniform(0.2, 1.0)), 3)
    # the sparse form: N x N numbers would not fit a scenario file at N = 1024 (1 MiB at most)
    edges = ",\n  ".join(f'["a{i}", "a{j}", {adj[i, j]:g}]' for i, j in zip(*np.nonzero(adj), strict=True))
    agents = "".join(
        f'[[agents]]\nid = "a{i}"\nrole = "{"leader" if i == 0 else "follower"}"\nx0 = [{rng.uniform(-1, 1):.4f}, {rng.uniform(-1, 1):.4f}]\n\n'
        for i in range(N)
    )
    return f"""name = "random{N}"
dt = 0.01
t_final = {t_final}
seed = {seed}

[game]
solver = "coupled"

[defaults]
A = [[0.0, 1.0], [-4.0, -4.0]]
B = [[0.0], [1.0]]

{agents}
[graph]
edges = [
  {edges}]

[reference]
kind = "sinusoid"
amplitude = 0.5
omega = 1.0
vector = [1.0, 0.0]

[hybrid]
enabled = false
"""
