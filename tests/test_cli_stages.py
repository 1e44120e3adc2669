"""The stage lines of a long command: nothing for a quick stage, a line past a second and one at its end."""

from __future__ import annotations

import io
import time

from hanes_agents.cli.stages import Stages


def test_a_stage_past_a_second_says_so_and_a_quick_one_says_nothing():
    out = io.StringIO()
    st = Stages("hanes validate", out)
    try:
        with st.stage("quick"):
            time.sleep(0.2)
        with st.stage("loading big.toml"):
            time.sleep(1.4)
    finally:
        st.close()
    lines = out.getvalue().splitlines()
    assert lines[0] == "hanes validate: loading big.toml (1 s so far)", lines
    assert lines[-1].startswith("hanes validate: loading big.toml: done in 1.") and len(lines) == 2, lines
