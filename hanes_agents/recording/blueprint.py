"""Default Rerun blueprint for a HANES run recording (see :mod:`.layout` for the entities)."""

from __future__ import annotations

import rerun.blueprint as rrb

from hanes_agents.recording import layout as L
from hanes_agents.scenario import Scenario


def default_blueprint(sc: Scenario) -> rrb.Blueprint:
    """Series per agent on the left (states with the reference, the threshold band and the
    jump marks; controls; |e_i| with the tolerance; values), the graph, the events and the
    piecewise-constant modes and link series on the right.  Paused at the start.

    Contents are listed per entity (not a ``*`` in the middle of a path), so a recording
    of another scenario opened beside this one (another application id, another
    blueprint) never lands in these views.
    """
    graphical = sc.game.type == "graphical"
    guides = [L.THRESHOLD_PATH, L.BAND_PATH] if sc.hybrid.enabled else []
    states = [*L.agent_paths(sc, "x"), *L.agent_paths(sc, "jumps"), *guides]
    if graphical:
        states.append(L.REFERENCE_PATH)
    series = rrb.Vertical(
        rrb.TimeSeriesView(
            name="States x_i" + (" (dashed: reference x_0; grey: jump threshold)" if graphical else ""),
            origin="/",
            contents=states,
        ),
        rrb.TimeSeriesView(name="Controls u_i (held over each step)", origin="/", contents=L.agent_paths(sc, "u")),
        rrb.TimeSeriesView(
            name="True local error |e_i| (grey: tolerance)",
            origin="/",
            contents=[*L.agent_paths(sc, "e_norm"), L.TOLERANCE_PATH],
        ),
        rrb.TimeSeriesView(name="Value functions V_i", origin="/", contents=L.agent_paths(sc, "V")),
    )
    events = [*L.agent_paths(sc, "events"), L.FAULTS_PATH]
    side = rrb.Vertical(
        rrb.GraphView(name="Communication graph (red: emergency mode)", origin=L.GRAPH_PATH),
        rrb.TextLogView(name="Events", origin="/", contents=events),
        rrb.TimeSeriesView(name="Modes (0 normal, 1 emergency)", origin="/", contents=L.agent_paths(sc, "mode")),
        rrb.TimeSeriesView(
            name=f"Link states ({L.LINK_STATES})", origin="/links", contents=L.link_paths(sc, "state") or "/links/**"
        ),
        rrb.TimeSeriesView(
            name="Messages dropped per link (count)", origin="/links", contents=L.link_paths(sc, "dropped")
        ),
        row_shares=[3, 2, 1, 1, 1],
    )
    docs = rrb.Tabs(
        rrb.TextDocumentView(name="Scenario", origin="/run/scenario"),
        rrb.TextDocumentView(name="Nash", origin="/run/nash"),
        rrb.TextDocumentView(name="Messages", origin="/run/messages"),
        rrb.TextDocumentView(name="Recorder", origin="/run/recorder"),
    )
    return rrb.Blueprint(
        rrb.Horizontal(series, rrb.Vertical(side, docs, row_shares=[4, 1]), column_shares=[3, 2]),
        rrb.TimePanel(timeline="sim_time", play_state="paused"),
        collapse_panels=False,
    )
