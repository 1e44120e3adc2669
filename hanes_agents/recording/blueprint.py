"""Default Rerun blueprint for a HANES run recording."""

from __future__ import annotations

from collections.abc import Sequence

import rerun.blueprint as rrb


def _paths(agent_ids: Sequence[str], leaf: str) -> list[str] | str:
    if not agent_ids:  # unknown agents: show the whole /agents subtree
        return "/agents/**"
    return [f"/agents/{a}/{leaf}" for a in agent_ids]


def default_blueprint(agent_ids: Sequence[str], link_paths: Sequence[str] | None = None) -> rrb.Blueprint:
    """Time series of x/u/e/V per agent; the /comm graph, the /events log, modes and link states.

    Contents are listed explicitly per agent and link (rather than a ``*`` wildcard in
    the middle of a path) so the blueprint only depends on plain entity-path filters.
    """
    ids = [str(a) for a in agent_ids]
    series = rrb.Vertical(
        rrb.TimeSeriesView(name="States x", origin="/agents", contents=_paths(ids, "x")),
        rrb.TimeSeriesView(name="Controls u", origin="/agents", contents=_paths(ids, "u")),
        rrb.TimeSeriesView(name="Errors e", origin="/agents", contents=_paths(ids, "e")),
        rrb.TimeSeriesView(name="Value functions V", origin="/agents", contents=_paths(ids, "V")),
    )
    side = rrb.Vertical(
        rrb.GraphView(name="Communication graph", origin="/comm"),
        rrb.TextLogView(name="Events", origin="/events"),
        rrb.TimeSeriesView(name="Modes (1 = emergency)", origin="/agents", contents=_paths(ids, "mode")),
        rrb.TimeSeriesView(
            name="Link states (0 up, 1 lossy, 2 down)",
            origin="/links",
            contents=[f"{p}/state" for p in link_paths] if link_paths else "/links/**",
        ),
    )
    return rrb.Blueprint(
        rrb.Horizontal(series, side, column_shares=[3, 1]),
        rrb.TimePanel(timeline="sim_time"),
        collapse_panels=False,
    )
