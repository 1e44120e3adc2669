"""Where a run lives in its recording, and how the viewer draws it.

Entity paths (``<id>`` an agent id, ``<l>`` a link ``src->dst``)::

    /agents/<id>/x, u, e, V, mode     the agent's telemetry, a series per record field
                                      (hanes_agents/agent/record.py; e: the error it runs on)
    /agents/<id>/e_true, e_norm       its true local error, from every agent's state
    /agents/<id>/jumps                x before (star) and after (circle) each jump
    /agents/<id>/broadcasts           a mark at each step it broadcast its state (at height i + 1)
    /agents/<id>/P_hat                the critic's value estimate (gain_source = "critic")
    /agents/<id>/held                 what it holds of each in-neighbour j (the x_hat_ij its error
                                      uses; n series per j, in j's colour)
    /agents/<id>/held_age             how old each held value is, in steps (one series per j)
    /agents/<id>/events               its jumps, declined jumps, mode switches, disturbances
    /reference/x                      the reference x_0(t) (graphical game)
    /hybrid/threshold, /hybrid/band   the agent-level jump threshold mu and mu +- band
    /metrics/tolerance                the convergence tolerance on |e_i|
    /links/<l>/state, dropped, delay, loss   (planned; dropped: cumulative count)
    /links/<l>/message_delay          each delivered state's delay in steps, at its send step
    /faults                           process faults, planned and router outages, failed reconfigured loops
    /comm                             the communication graph (fixed layout) over time
    /comm/labels                      the agents' labels beside its nodes
    /run/scenario, /run/nash, /run/stability, /run/messages, /run/recorder   Markdown documents

Identity: application id ``hanes-<scenario name>`` (Rerun keeps one blueprint per
application, so two scenarios opened side by side keep their own layouts), the run's
name as the recording name, and the run's facts as recording properties.
"""

from __future__ import annotations

import hashlib
import math
import re
import socket
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr

from hanes_agents import __version__
from hanes_agents.agent import FIELDS, Field
from hanes_agents.results import GUIDE, agent_colour, agent_label
from hanes_agents.scenario import Scenario

REFERENCE_PATH = "/reference/x"
THRESHOLD_PATH = "/hybrid/threshold"
BAND_PATH = "/hybrid/band"
TOLERANCE_PATH = "/metrics/tolerance"
FAULTS_PATH = "/faults"
GRAPH_PATH = "/comm"
GRAPH_LABELS_PATH = "/comm/labels"
MODE_COLOURS = ((150, 150, 150), (220, 40, 40))  # graph nodes: normal, emergency
REFERENCE_COLOUR = (235, 235, 235)  # the viewer's background is dark (the PNG figures draw it dark)
LINK_STATES = "0 up, 1 lossy, 2 down"


def agent_path(agent_id: str, leaf: str) -> str:
    return f"/agents/{agent_id}/{leaf}"


# A record field is drawn under /agents/<id>/<its name> as a series (in the agent's colour,
# a line per component of the agent's own part, steps if it is piecewise constant), except a
# boolean field: a mark at each step where it is true (at height i + 1), under the leaf named here.
MARK_LEAVES = {"broadcast": "broadcasts"}


def is_marks(f: Field) -> bool:
    """Whether record field ``f`` is drawn as marks (a boolean), not as a series."""
    return f.dtype is np.bool_


def field_path(agent_id: str, f: Field) -> str:
    """The entity of agent ``agent_id``'s record field ``f``."""
    return agent_path(agent_id, MARK_LEAVES.get(f.name, f.name) if is_marks(f) else f.name)


def link_name(sc: Scenario, src: int, dst: int) -> str:
    return f"{sc.agents[src].id}->{sc.agents[dst].id}"


def link_path(sc: Scenario, src: int, dst: int, leaf: str | None = None) -> str:
    """Entity of the directed link src -> dst: ``/links/<src id>-><dst id>`` (``>`` escaped for Rerun)."""
    base = "/links/" + rr.escape_entity_path_part(link_name(sc, src, dst))
    return base if leaf is None else f"{base}/{leaf}"


def message_links(sc: Scenario) -> list[tuple[int, int]]:
    """The links messages flow on, ``(src, dst)``, in receiver-major order: every agent's
    :func:`in_neighbours`."""
    return [(j, i) for i in range(sc.N) for j in in_neighbours(sc, i)]


def in_neighbours(sc: Scenario, i: int) -> list[int]:
    """The agents whose messages agent ``i`` uses, in slot order: its adjacency row, none for a
    leader (a leader hears nobody; its error is its own)."""
    W = sc.graph.adjacency
    return [] if sc.agents[i].role == "leader" else [j for j in range(sc.N) if j != i and W[i, j] > 0]


def application_id(sc: Scenario) -> str:
    """``hanes-<scenario name>``, in the characters Rerun keeps as they are."""
    return "hanes-" + re.sub(r"[^A-Za-z0-9_-]", "_", sc.name)


def graph_positions(sc: Scenario, radius: float = 100.0) -> list[tuple[float, float]]:
    """Fixed node positions: a circle in agent order, the first agent at the top."""
    out = []
    for i in range(sc.N):
        a = math.pi / 2 - 2 * math.pi * i / max(1, sc.N)
        out.append((radius * math.cos(a), -radius * math.sin(a)))
    return out


def _git_revision() -> str:
    """The HANES source tree's git revision, or ``unknown`` (an installed copy has none)."""
    root = Path(__file__).resolve().parents[2]
    try:
        out = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--short=12", "HEAD"], capture_output=True, text=True, timeout=5
        )
    except (OSError, subprocess.TimeoutExpired):
        return "unknown"
    return out.stdout.strip() if out.returncode == 0 and out.stdout.strip() else "unknown"


def run_properties(sc: Scenario, scenario_text: str, *, mode: str, run_id: str) -> dict[str, Any]:
    """The recording's properties: what was run, where, when and with which HANES."""
    return {
        "scenario": sc.name,
        "scenario_sha256": hashlib.sha256(scenario_text.encode()).hexdigest(),
        "seed": sc.seed,
        "solver": sc.game.solver,
        "gain_source": sc.game.gain_source,
        "mode": mode,
        "run_id": run_id,
        "git_revision": _git_revision(),
        "host": socket.gethostname(),
        "start_time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "hanes_version": __version__,
    }


def _lines(label: str, sym: str, d: int, colour: tuple[int, int, int], step: bool) -> rr.SeriesLines:
    """An agent's d series in its colour, named by its label (and the component when d > 1)."""
    return rr.SeriesLines(
        names=[label if d == 1 else f"{label} {sym}[{q}]" for q in range(d)],
        colors=[colour] * d,
        widths=[1.5] * d,
        interpolation_mode="StepAfter" if step else None,
    )


def series_styles(sc: Scenario) -> list[tuple[str, rr.AsComponents]]:
    """Static styles of every series: one colour and label per agent in every view, step
    interpolation for what is piecewise constant, guides in grey."""
    out: list[tuple[str, rr.AsComponents]] = []
    n, c = sc.n, sc.hybrid.component
    for i, a in enumerate(sc.agents):
        col, lab = agent_colour(i), agent_label(a)
        for f in FIELDS:  # every declared field (a critic's P_hat too: a style without data is harmless)
            if is_marks(f):
                style: rr.AsComponents = rr.SeriesPoints(
                    names=[lab], colors=[col], markers=["circle"], marker_sizes=[1.5]
                )
            else:
                style = _lines(lab, f.name, math.prod(f.own_dims(a)), col, f.piecewise)
            out.append((field_path(a.id, f), style))
        out.append((agent_path(a.id, "e_true"), _lines(lab, "e", n, col, False)))
        out.append((agent_path(a.id, "e_norm"), _lines(lab, "|e|", 1, col, False)))
        nbrs = [sc.agents[j] for j in in_neighbours(sc, i)]
        if nbrs:  # a held value changes when a message lands: steps, in the sender's colour
            out.append(
                (
                    agent_path(a.id, "held"),
                    rr.SeriesLines(
                        names=[
                            f"{b.id} held by {a.id}" + (f" x[{q}]" if n > 1 else "") for b in nbrs for q in range(n)
                        ],
                        colors=[agent_colour(sc.index(b.id)) for b in nbrs for _ in range(n)],
                        widths=[1.5] * (n * len(nbrs)),
                        interpolation_mode="StepAfter",
                    ),
                )
            )
            out.append(
                (
                    agent_path(a.id, "held_age"),
                    rr.SeriesLines(
                        names=[f"{a.id}: age of {b.id}" for b in nbrs],
                        colors=[agent_colour(sc.index(b.id)) for b in nbrs],
                        widths=[1.0] * len(nbrs),
                        interpolation_mode="StepAfter",
                    ),
                )
            )
        out.append(
            (
                agent_path(a.id, "jumps"),
                rr.SeriesPoints(
                    names=[f"{lab} x[{c}] before jump", f"{lab} x[{c}] after jump"],
                    colors=[col, col],
                    markers=["asterisk", "circle"],
                    marker_sizes=[6.0, 4.0],
                ),
            )
        )
    if sc.game.type == "graphical":
        out.append(
            (
                REFERENCE_PATH,
                rr.SeriesLines(
                    names=["reference x_0" if n == 1 else f"reference x_0[{q}]" for q in range(n)],
                    colors=[REFERENCE_COLOUR] * n,
                    widths=[1.0] * n,
                ),
            )
        )
    out.append((THRESHOLD_PATH, rr.SeriesLines(names=["threshold mu"], colors=[GUIDE], widths=[1.0])))
    out.append((BAND_PATH, rr.SeriesLines(names=["mu - band", "mu + band"], colors=[GUIDE, GUIDE], widths=[0.5, 0.5])))
    out.append((TOLERANCE_PATH, rr.SeriesLines(names=["tolerance"], colors=[GUIDE], widths=[1.0])))
    for q, (src, dst) in enumerate(message_links(sc)):
        col = agent_colour(q)
        name = link_name(sc, src, dst)
        for leaf in ("state", "dropped", "delay", "loss"):
            out.append(
                (
                    link_path(sc, src, dst, leaf),
                    rr.SeriesLines(names=[name], colors=[col], widths=[1.5], interpolation_mode="StepAfter"),
                )
            )
        out.append(
            (
                link_path(sc, src, dst, "message_delay"),
                rr.SeriesPoints(names=[name], colors=[col], markers=["circle"], marker_sizes=[1.5]),
            )
        )
    return out


def link_paths(sc: Scenario, leaf: str) -> list[str]:
    return [link_path(sc, s, d, leaf) for s, d in message_links(sc)]


def agent_paths(sc: Scenario, leaf: str) -> list[str]:
    return [agent_path(a.id, leaf) for a in sc.agents]
