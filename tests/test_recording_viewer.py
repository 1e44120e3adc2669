"""The partition recording in the real Rerun viewer (native, on Xvfb with Mesa's software
Vulkan driver), checked by its pixels: the outage is drawn as a box, and each agent has
one colour in every view.  Skipped, saying why, only where that renderer is absent.

Regions are fractions of the screenshot for the default blueprint at 1600 x 1000 (the
viewer's own panels included): the series on the left, the link states on the right.
"""

from __future__ import annotations

import numpy as np
import pytest

from hanes_agents.recording import screenshot, software_renderer_problem
from hanes_agents.results import agent_colour

pytestmark = pytest.mark.skipif(
    software_renderer_problem() is not None, reason=f"no software renderer: {software_renderer_problem()}"
)

T_FINAL = 14.0  # the partition scenario's horizon: the plots span it


@pytest.fixture(scope="module")
def shot(partition_run, tmp_path_factory):
    from PIL import Image

    root, _, _ = partition_run
    out = screenshot(root / "run" / "run.rrd", tmp_path_factory.mktemp("viewer") / "partition.png")
    img = np.asarray(Image.open(out).convert("RGB")).astype(int)
    return img


def _mask(region: np.ndarray, rgb: tuple[int, int, int], tol: int = 40) -> np.ndarray:
    return np.abs(region - np.array(rgb)).sum(axis=2) < tol


def _panel(img: np.ndarray, x: tuple[float, float], y: tuple[float, float]) -> np.ndarray:
    H, W, _ = img.shape
    return img[int(y[0] * H) : int(y[1] * H), int(x[0] * W) : int(x[1] * W)]


LEFT = (0.135, 0.41)  # the plot areas of the four time-series views, left of their legends
VIEWS = {"states": (0.065, 0.195), "controls": (0.245, 0.378), "errors": (0.423, 0.556), "values": (0.603, 0.735)}
LINKS = ((0.545, 0.77), (0.485, 0.54))  # the link-state view


def test_the_outage_is_a_box_not_a_ramp(shot):
    panel = _panel(shot, *LINKS)
    # the two cut links (2->3, 2->4) have the colours of links 1 and 3 (whichever is on top);
    # at "lossy" all five links lie on one level, drawn in the colour of the last
    cut = _mask(panel, agent_colour(1)) | _mask(panel, agent_colour(3))
    every = cut.copy()
    for q in range(5):
        every |= _mask(panel, agent_colour(q))
    cols = np.flatnonzero(cut.any(axis=0))
    assert len(cols), "the cut links are not drawn in the link-state view"
    a, b = cols.min(), cols.max()
    assert b - a > 100, (a, b)  # wide: the outage lasts 4 s of the 14
    top = [np.median(np.flatnonzero(cut[:, c])) for c in range(a + 4, b - 3) if cut[:, c].any()]
    low = [
        np.median(np.flatnonzero(every[:, c]))
        for c in [*range(a - 4), *range(b + 5, panel.shape[1])]
        if every[:, c].any()
    ]
    assert len(top) > 0.8 * (b - a - 7) and len(low) > 100
    assert max(top) - min(top) <= 2 and max(low) - min(low) <= 2  # both levels flat: no slope
    height = np.median(low) - np.median(top)
    assert height > 10  # down (2) drawn above lossy (1)
    for edge in (a, b):  # and joined by vertical edges, as a box is (a ramp has none)
        assert cut[:, max(0, edge - 1) : edge + 2].any(axis=1).sum() >= 0.6 * height, edge


def test_each_agent_has_one_colour_in_every_view(shot):
    for name, y in VIEWS.items():
        panel = _panel(shot, LEFT, y)
        # follower 1 (blue) and follower 4 (pink, drawn over 3) are visible in every view; the
        # leader in every view but the states, where the reference runs over it
        for i in (0, 3) if name == "states" else (0, 1, 3):
            assert _mask(panel, agent_colour(i)).sum() > 300, (name, i)
