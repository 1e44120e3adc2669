"""HANES control side: scenarios, Nash solvers, hybrid logic, simulator, agents, recorder."""

__version__ = "0.1.0"
