"""Telemetry records as the recorder files them, without a bus (the bytes a process sends,
handed to the recorder's own handler): the layout round-trips, the ledger counts steps, a
restarted process's resent steps are filed once, and a forged sequence number is refused."""

from __future__ import annotations

import numpy as np

from hanes_agents.agent import build_plant
from hanes_agents.recording import layout as L
from hanes_agents.recording import read_rrd
from hanes_agents.recording.live import LiveRun
from hanes_agents.recording.recorder import Recorder
from hanes_agents.recording.writer import RunRecording
from hanes_agents.runtime import RecordLayout
from hanes_agents.scenario import load_scenario
from hanes_bus import codec

LF = "scenarios/leader_follower.toml"


def _rows(layout: RecordLayout, first: int, S: int, q: int = 1) -> np.ndarray:
    """Rows of steps first .. first + S - 1 whose x is the step number (to tell them apart)."""
    rng = np.random.default_rng(first)
    out = []
    for k in range(first, first + S):
        out.append(
            layout.pack(
                {
                    "x": np.full((q, layout.n), float(k)),
                    "u": rng.normal(size=(q, layout.m)),
                    "e": rng.normal(size=(q, layout.n)),
                    "V": rng.random(q),
                    "mode": np.zeros(q),
                    "broadcast": np.ones(q),
                    "wall": np.full(q, 1.7e9 + k),
                    "held": rng.normal(size=(q, layout.slots, layout.n)),
                    "held_step": np.full((q, layout.slots), k - 1),
                }
            )
        )
    return np.stack(out)


def test_layout_round_trips_and_its_slots_are_the_message_links():
    sc = load_scenario(LF)
    plant = build_plant(sc)
    lay = RecordLayout.of(sc, plant)
    rng = np.random.default_rng(1)
    q = 3
    parts = {
        "x": rng.normal(size=(q, sc.n)),
        "u": rng.normal(size=(q, sc.m)),
        "e": rng.normal(size=(q, sc.n)),
        "V": rng.random(q),
        "mode": np.array([0, 1, 0]),
        "broadcast": np.array([True, False, True]),
        "wall": np.full(q, 1.7e9 + 0.25),
        "held": rng.normal(size=(q, lay.slots, sc.n)),
        "held_step": np.array([[3, -1], [0, 7], [5, 5]])[:, : lay.slots],
    }
    block = lay.pack(parts)
    assert block.shape == (q, lay.width)
    back = lay.unpack(np.stack([block, block]))  # leading axes are kept
    for name, v in parts.items():
        assert np.array_equal(back[name][1], v.astype(float)), name
    # the recorder reads slot s of agent i as in-neighbour plant.nbr[i, s]: the senders of message_links
    for i in range(sc.N):
        assert [int(plant.nbr[i, s]) for s in range(lay.slots) if plant.nbr_w[i, s] > 0] == L.in_neighbours(sc, i)


def test_ledger_counts_steps_and_files_each_step_once(tmp_path):
    sc = load_scenario(LF)
    lay = RecordLayout.of(sc)
    out = tmp_path / "r.rrd"
    r = Recorder(sc, "run1", out, [])
    rec = RunRecording(out, L.application_id(sc), recording_id="run1")
    r.live = live = LiveRun(sc, rec)
    key = r.keys.host("1", "record")

    def send(first: int, S: int, seq: int | None = None) -> None:
        body = {"ids": ["1"], "first": first, "rows": _rows(lay, first, S), "drops": [], "delays": []}
        seq = first + 1 if seq is None else seq
        r._absorb((key, codec.encode("record", "1", seq, first + S - 1, 0.0, body)))

    led = lambda: r.ledger["host/1/record"]  # noqa: E731
    send(0, 5)
    assert (led()["received"], led()["missing"], live.samples) == (1, 0, 5)
    send(10, 5)  # steps 5..9 never came
    assert (led()["received"], led()["missing"], live.samples) == (2, 5, 10)
    send(12, 5)  # a restarted process resends 12..14: only 15 and 16 are new
    assert (led()["received"], led()["duplicates"], live.samples) == (3, 0, 12)
    send(0, 3)  # all filed already
    assert (led()["duplicates"], live.samples) == (1, 12)
    invalid = r.decoder.counts["invalid"]
    send(20, 2, seq=10**6)  # a sequence number that is not its first step's: the ledger is not moved
    assert r.decoder.counts["invalid"] == invalid + 1 and led()["missing"] == 5 and live.samples == 12
    live.flush(final=True)
    rec.close()
    steps, x = read_rrd(out).scalars(L.agent_path("1", "x"))
    want = [*range(5), *range(10, 17)]
    assert steps.tolist() == want and x[:, 0].tolist() == [float(k) for k in want]
