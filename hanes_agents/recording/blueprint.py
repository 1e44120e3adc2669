"""Default Rerun blueprint for a HANES run recording (see :mod:`.layout` for the entities)."""

from __future__ import annotations

import rerun.blueprint as rrb

from hanes_agents.agent import fields_of
from hanes_agents.recording import layout as L
from hanes_agents.scenario import Scenario

# the record fields with a view of their own below (e, the error an agent runs on, is in the
# recording without one: the true error's norm is what the views show); any other field of a
# run gets a tab of its own beside the critic's
PLACED = {"x", "u", "e", "V", "mode", "broadcast", "P_hat"}


def _series(**kw) -> rrb.TimeSeriesView:
    """A time-series view with its legend in the top right corner, off the start of the run
    (where the transients and the first jumps are)."""
    return rrb.TimeSeriesView(plot_legend=rrb.PlotLegend(corner="RightTop"), **kw)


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
        _series(
            name="States x_i"
            + (" (white: reference x_0)" if graphical else "")
            + (" (grey: threshold mu +- band; jumps * before, o after)" if guides else ""),
            origin="/",
            contents=states,
        ),
        _series(name="Controls u_i (held over each step)", origin="/", contents=L.agent_paths(sc, "u")),
        _series(
            name="True local error |e_i| (grey: tolerance)",
            origin="/",
            contents=[*L.agent_paths(sc, "e_norm"), L.TOLERANCE_PATH],
        ),
        _series(name="Value functions V_i", origin="/", contents=L.agent_paths(sc, "V")),
    )
    events = [*L.agent_paths(sc, "events"), L.FAULTS_PATH]
    others = [
        _series(name=f"{f.name}: {f.doc}", origin="/", contents=[L.field_path(a.id, f) for a in sc.agents])
        for f in fields_of(sc)
        if f.name not in PLACED
    ]
    side = rrb.Vertical(
        rrb.GraphView(name="Communication graph (red: emergency mode)", origin=L.GRAPH_PATH),
        rrb.TextLogView(name="Events", origin="/", contents=events),
        _series(
            name="Modes (0 normal, 1 emergency)",
            origin="/",
            contents=L.agent_paths(sc, "mode"),
            axis_y=rrb.ScalarAxis(range=(-0.25, 1.25)),  # both levels inside the plot, not on its border
        ),
        _series(
            name=f"Link states ({L.LINK_STATES})",
            origin="/links",
            contents=L.link_paths(sc, "state") or "/links/**",
            axis_y=rrb.ScalarAxis(range=(-0.3, 2.3)),
        ),
        rrb.Tabs(
            _series(name="Dropped per link (count)", origin="/links", contents=L.link_paths(sc, "dropped")),
            _series(name="Delay per state (steps)", origin="/links", contents=L.link_paths(sc, "message_delay")),
            _series(name="Broadcasts (agent i at height i)", origin="/", contents=L.agent_paths(sc, "broadcasts")),
            _series(name="Held values x_hat_ij (what i uses of j)", origin="/", contents=L.agent_paths(sc, "held")),
            _series(name="Age of held values (steps)", origin="/", contents=L.agent_paths(sc, "held_age")),
            *(
                [_series(name="Critic P_hat", origin="/", contents=L.agent_paths(sc, "P_hat"))]
                if sc.game.gain_source == "critic"
                else []
            ),
            *others,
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
