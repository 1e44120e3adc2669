"""HANES control side: scenarios, Nash solvers, hybrid logic, simulator, agents, recorder.

Rooms, bottom to top; each imports only rooms below it (and :mod:`hanes_bus`), which
``tests/test_layout.py`` checks:

1. ``linear``     LTI and graph foundations (zero-order hold, PBH, M = L~ + G)
2. ``scenario``   TOML files in, a validated :class:`~hanes_agents.scenario.Scenario` out
3. ``nash``       Riccati/Lyapunov solvers and the Nash strategies of the games
4. ``hybrid``     flow/jump sets, the jump map and decision, event-trigger rules
5. ``agent``      one step of a group of agents (plant, Group, critic, emergency mode)
6. ``simulate``   the reference simulator: every agent in one process
7. ``results``    metrics, metrics.json and trajectory.npz, figures
8. ``runtime``    agent processes over Zenoh: launcher, host, loops, rejoin, router
9. ``recording``  the Rerun side: recorder process, .rrd writer/reader, blueprint, viewer, report
10. ``sweep``     campaigns of runs
11. ``cli``       the ``hanes`` command
"""

__version__ = "0.1.0"
