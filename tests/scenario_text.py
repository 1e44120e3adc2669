"""Small scenario files written by tests (a chain: leader 1 -> 2 -> 3)."""

from __future__ import annotations

CHAIN = """
name = "chain"
dt = 0.01
t_final = {t_final}
seed = {seed}

[game]
type = "graphical"
solver = "{solver}"

[defaults]
A = [[-1.0]]
B = [[1.0]]
Q = [[1.0]]
R = [[1.0]]
jump_weight = 0.4

[[agents]]
id = "1"
role = "leader"
x0 = [2.0]

[[agents]]
id = "2"
x0 = [1.5]

[[agents]]
id = "3"
x0 = [1.0]

[graph]
adjacency = [[0, 0, 0], [1, 0, 0], [0, 1, 0]]

[reference]
kind = "constant"
value = 0.0

[hybrid]
enabled = {hybrid}

[trigger]
rule = "{rule}"

[faults.default]
delay = {delay}
loss = {loss}
"""


def chain(t_final=3.0, seed=1, solver="decoupled", hybrid="false", rule="periodic", delay=0, loss=0.0, extra="") -> str:
    return (
        CHAIN.format(t_final=t_final, seed=seed, solver=solver, hybrid=hybrid, rule=rule, delay=delay, loss=loss)
        + extra
    )
