"""One colour and one label per agent, shared by the PNG figures and the Rerun recording,
so that agent 2 is the same colour in every view and every file."""

from __future__ import annotations

import colorsys

from hanes_agents.scenario import Agent, Scenario

# Okabe & Ito's colour-blind-safe palette, then matplotlib's tab10 without its grey
_PALETTE = (
    (0, 114, 178),
    (230, 159, 0),
    (0, 158, 115),
    (204, 121, 167),
    (86, 180, 233),
    (213, 94, 0),
    (240, 228, 66),
    (148, 103, 189),
    (140, 86, 75),
    (23, 190, 207),
)
REFERENCE = (20, 20, 20)  # the reference x_0(t): near black, drawn dashed in the figures
GUIDE = (130, 130, 130)  # thresholds, bands and tolerances


def agent_colour(i: int) -> tuple[int, int, int]:
    """Agent i's colour (0-255 RGB): the palette, then golden-ratio hues beyond it."""
    if i < len(_PALETTE):
        return _PALETTE[i]
    h = (0.61803398875 * i) % 1.0
    r, g, b = colorsys.hsv_to_rgb(h, 0.65, 0.85)
    return round(255 * r), round(255 * g), round(255 * b)


def agent_colours(sc: Scenario) -> list[tuple[int, int, int]]:
    return [agent_colour(i) for i in range(sc.N)]


def mpl_colour(rgb: tuple[int, int, int]) -> tuple[float, float, float]:
    """The same colour for matplotlib (0-1 floats)."""
    return rgb[0] / 255, rgb[1] / 255, rgb[2] / 255


def agent_label(agent: Agent) -> str:
    """``"2 (leader)"``, ``"p1 (pursuer)"``: the id with its role, in every legend."""
    return f"{agent.id} ({agent.role})"
