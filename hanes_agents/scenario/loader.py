"""Scenario files in, a validated :class:`~hanes_agents.scenario.model.Scenario` out: reading, assembly, errors."""

from __future__ import annotations

import stat
import tomllib
from collections.abc import Sequence
from pathlib import Path

from hanes_agents.scenario.agents_section import agents_section, graph_section
from hanes_agents.scenario.errors import ScenarioError
from hanes_agents.scenario.faults_section import emergency_section, faults_section
from hanes_agents.scenario.game_section import game_section, reference_section
from hanes_agents.scenario.hybrid_section import events_section, hybrid_section, trigger_section
from hanes_agents.scenario.model import GAME_TYPES, Agent, Scenario
from hanes_agents.scenario.overrides import apply_overrides, blame
from hanes_agents.scenario.table import Table

TOP_KEYS = (
    "name",
    "description",
    "dt",
    "t_final",
    "seed",
    "game",
    "defaults",
    "agents",
    "graph",
    "cost",
    "reference",
    "hybrid",
    "trigger",
    "events",
    "metrics",
    "faults",
    "emergency",
)


# -- size -----------------------------------------------------------------------------------
SEED_MAX = 2**63 - 1  # seeds are mixed as 64-bit integers (hanes_bus.seeded)
MAX_RECORD_BYTES = 2 << 30  # what a run may hold in per-step records, in one process


def record_bytes(steps: int, agents: Sequence[Agent], critic: bool) -> int:
    """Bytes of the per-step records of a run (x, e, e_true, ref, u, V, flags; P_hat with the critic)."""
    per_step = sum(4 * a.n + a.m + 4 + (a.n * a.n if critic else 0) for a in agents)
    return 8 * steps * per_step


def _check_size(top: Table, dt: float, t_final: float, agents: Sequence[Agent], game_t: Table) -> None:
    """Refuse up front what would exhaust the memory later (10^9 steps, dt = 1e-300 ...)."""
    steps = t_final / dt + 1
    critic = game_t.raw("gain_source", "solver") == "critic"
    need = record_bytes(int(min(steps, 1e18)), agents, critic)
    if need > MAX_RECORD_BYTES:
        raise top.error(
            "t_final",
            f"t_final / dt = {steps:.3g} steps x {len(agents)} agents needs ~{need / 2**30:.3g} GiB of per-step "
            f"records (at most {MAX_RECORD_BYTES / 2**30:g} GiB): raise dt or shorten t_final",
        )


# -- entry points ---------------------------------------------------------------------------
def _build(raw: dict, file: str) -> Scenario:
    top = Table(raw, "", file)
    top.check_keys(TOP_KEYS)
    dt = top.get_float("dt", 0.01, gt=0)
    t_final = top.get_float("t_final", 10.0, gt=0)
    if t_final < dt:
        raise top.error("t_final", f"must be >= dt = {dt:g}, got {t_final:g}")
    game_t = top.table("game")
    game_t.check_keys(("type", "solver", "gain_source", "covariance", "coupled", "fixed", "cooperative", "critic"))
    gtype = game_t.get_str("type", "graphical", GAME_TYPES)
    agents = agents_section(top, gtype, dt)
    _check_size(top, dt, t_final, agents, game_t)
    ids = [a.id for a in agents]
    graph = graph_section(top.table("graph"), agents, gtype)
    metrics = top.table("metrics")
    metrics.check_keys(("tolerance",))
    faults = faults_section(top.table("faults"), ids, graph.adjacency, dt, t_final)
    return Scenario(
        name=top.get_str("name", Path(file).stem),
        path=file,
        dt=dt,
        t_final=t_final,
        seed=top.get_int("seed", 0, ge=0, le=SEED_MAX),
        agents=agents,
        graph=graph,
        reference=reference_section(top, agents, gtype),
        game=game_section(game_t, top.table("cost"), agents, gtype),
        hybrid=hybrid_section(top.table("hybrid"), agents[0].n, len(agents)),
        trigger=trigger_section(top.table("trigger")),
        events=events_section(top, ids, agents[0].n, t_final),
        faults=faults,
        emergency=emergency_section(top.table("emergency"), dt, faults),
        tolerance=metrics.get_float("tolerance", 0.05, gt=0),
        description=top.get_str("description", ""),
    )


def load_scenario_text(text: str, file: str = "<string>", overrides: Sequence[str] = ()) -> Scenario:
    """Parse and validate scenario TOML ``text``; ``file`` is only used in messages and ``Scenario.path``."""
    if isinstance(overrides, str):  # a lone "k=v" would otherwise be iterated character by character
        overrides = [overrides]
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(file, "", f"invalid TOML: {exc}") from None
    applied = apply_overrides(raw, overrides, file)
    try:
        return _build(raw, file)
    except ScenarioError as err:
        raise blame(err, applied) from None


MAX_FILE_BYTES = 1 << 20


def load_scenario(path: str | Path, overrides: Sequence[str] = ()) -> Scenario:
    """Read, parse and validate the scenario file at ``path``, after applying ``--set`` overrides."""
    file = str(path)
    p = Path(path)
    try:
        st = p.stat()
        if not stat.S_ISREG(st.st_mode):  # a FIFO would block for ever, /dev/zero fill the memory
            raise ScenarioError(file, "", "not a regular file (a scenario is a TOML file)")
        if st.st_size > MAX_FILE_BYTES:
            raise ScenarioError(
                file, "", f"{st.st_size} bytes: larger than a scenario can be ({MAX_FILE_BYTES} at most)"
            )
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(file, "", "no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(file, "", f"cannot read: {exc}") from None
    return load_scenario_text(text, file, overrides)
