"""PNG figures of a run in the layout of the paper's Fig. 2 / Fig. 5."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # no display on servers and CI
import matplotlib.pyplot as plt
import numpy as np

from hanes_agents.results.experiment import atomic_path
from hanes_agents.results.style import GUIDE, REFERENCE, agent_colour, agent_label, mpl_colour
from hanes_agents.scenario import Scenario
from hanes_agents.simulate import SimResult


def hybrid_arc_line(t: np.ndarray, x: np.ndarray, jumps: list[dict], c: int) -> tuple[np.ndarray, np.ndarray]:
    """One agent's state as a hybrid arc to draw: the samples, with each jump's pre- and
    post-jump points ``(t_j, x(t_j, j))``, ``(t_j, x(t_j, j + 1))`` inserted where it happened,
    so the line flows to the jump, drops vertically, and flows on (not a slope across the step)."""
    ts, xs = list(t), list(x[:, c])
    for jp in sorted(jumps, key=lambda j: float(j["t"]), reverse=True):  # from the back: indices stay valid
        k = int(np.searchsorted(t, float(jp["t"]) - 1e-12))  # the first sample at or after the jump
        ts[k:k] = [float(jp["t"]), float(jp["t"])]
        xs[k:k] = [float(jp["x_before"][c]), float(jp["x_after"][c])]
    return np.array(ts), np.array(xs)


def _outages(sc: Scenario, axes, legend_ax) -> None:
    """Shade every planned link outage or partition, in every panel (named in ``legend_ax``'s legend)."""
    for o in sc.faults.outages:
        for ax in axes:
            ax.axvspan(
                o.start * sc.dt,
                min(o.end, sc.steps - 1) * sc.dt,
                color="#d62728",
                alpha=0.08,
                lw=0,
                label=f"outage {o.name}".rstrip() if ax is legend_ax else None,
            )


def overview(sc: Scenario, res: SimResult, path: Path) -> Path:
    """(a) states as hybrid arcs with jump markers, (b) controls, (c) error norms, (d) value functions.
    Each agent has its colour of :mod:`hanes_agents.results.style` (as in the recording)."""
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    ids = [a.id for a in sc.agents]
    colour = [mpl_colour(agent_colour(i)) for i in range(sc.N)]
    label = [agent_label(a) for a in sc.agents]
    c = sc.hybrid.component
    ax = axes[0, 0]
    for i, aid in enumerate(ids):
        ax.plot(
            *hybrid_arc_line(res.t, res.x[:, i], [j for j in res.jumps if j["agent"] == aid], c),
            color=colour[i],
            label=label[i],
        )
    if sc.game.type == "graphical":
        ax.plot(res.t, res.ref[:, c], "--", color=mpl_colour(REFERENCE), lw=1, label="reference x_0")
    for jp in res.jumps:  # x(t, j) starred, x(t, j + 1) circled
        ax.plot(jp["t"], jp["x_before"][c], "k*", ms=9)
        ax.plot(jp["t"], jp["x_after"][c], "ko", ms=4, mfc="none")
    if sc.hybrid.enabled:
        for con in sc.hybrid.constraints:
            if con.kind == "threshold" and con.level == "agent":
                mu, band = con.params["mu"], con.params.get("band", 0.0)
                ax.axhline(mu, color=mpl_colour(GUIDE), lw=0.6, ls="-.", label=f"threshold mu = {mu:g}")
                if band:
                    ax.axhspan(mu - band, mu + band, color=mpl_colour(GUIDE), alpha=0.12, lw=0)
                break
    ax.set_title("(a) states x_i (* x(t, j) before a jump, o x(t, j+1) after)")
    ax.legend(fontsize=7, ncol=2)
    ax = axes[0, 1]
    for i in range(sc.N):
        ax.plot(res.t, res.u[:, i, 0], color=colour[i], label=label[i])
    ax.axhline(0, color="grey", lw=0.6)
    ax.set_title("(b) controls u_i")
    ax = axes[1, 0]
    norms = np.linalg.norm(res.e_true, axis=2)
    for i in range(sc.N):
        ax.semilogy(res.t, np.maximum(norms[:, i], 1e-12), color=colour[i], label=label[i])
    ax.axhline(sc.tolerance, color="k", ls="--", lw=0.8, label=f"tolerance {sc.tolerance:g}")
    ax.set_title("(c) local error norms |e_i|")
    ax.legend(fontsize=7)
    ax = axes[1, 1]
    for i in range(sc.N):
        ax.plot(res.t, res.V[:, i], color=colour[i], label=label[i])
    ax.set_title("(d) value functions V_i")
    for ax in axes[1]:
        ax.set_xlabel("t [s]")
    _outages(sc, list(axes.ravel()), axes[0, 1])
    axes[0, 1].legend(fontsize=7)
    fig.suptitle(f"{sc.name}  (seed {sc.seed})")
    fig.tight_layout()
    with atomic_path(path) as tmp, tmp.open("wb") as fh:  # no 0-byte PNG on a full disk
        fig.savefig(fh, format="png", dpi=110)
    plt.close(fig)
    return path


def critic(sc: Scenario, res: SimResult, P_ref: np.ndarray, path: Path, network: bool = True) -> Path:
    """Critic estimates P_hat_i(t) (first diagonal entry) against the reference: the network's
    value of the final critic policy (``network``), else the isolated discounted Riccati solution."""
    if res.P_hat is None:
        raise ValueError("the run has no critic estimates (P_hat)")
    fig, ax = plt.subplots(figsize=(8, 4))
    for i, a in enumerate(sc.agents):
        col = mpl_colour(agent_colour(i))
        ax.plot(res.t, res.P_hat[:, i, 0, 0], color=col, label=f"P_hat {agent_label(a)}")
        ax.axhline(P_ref[i, 0, 0], color=col, ls="--", lw=0.8)
    ax.set_xlabel("t [s]")
    what = "network value of the final policy" if network else "isolated discounted Riccati solution"
    ax.set_title(f"critic P_hat_i[0,0] (dashed: {what})")
    ax.legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(path) as tmp, tmp.open("wb") as fh:  # no 0-byte PNG on a full disk
        fig.savefig(fh, format="png", dpi=110)
    plt.close(fig)
    return path


def overlay(runs: list[tuple[str, Scenario, SimResult]], path: Path) -> Path:
    """Runs side by side: (a) every agent's state (its colour; one line style per run), (b) each
    run's worst true local error max_i |e_i| against its tolerance."""
    styles = ["-", "--", ":", "-."]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for q, (name, sc, res) in enumerate(runs):
        ls = styles[q % len(styles)]
        c = sc.hybrid.component
        for i, a in enumerate(sc.agents):
            axes[0].plot(
                res.t, res.x[:, i, c], ls, color=mpl_colour(agent_colour(i)), lw=1.2, label=f"{agent_label(a)}, {name}"
            )
        worst = np.nanmax(np.linalg.norm(res.e_true, axis=2), axis=1)
        axes[1].semilogy(res.t, np.maximum(worst, 1e-12), ls, color="k", lw=1.2, label=name)
        axes[1].axhline(sc.tolerance, color=mpl_colour(GUIDE), lw=0.8, ls=ls)
    axes[0].set_title("(a) states x_i (line style: run)")
    axes[0].legend(fontsize=6, ncol=2)
    axes[1].set_title("(b) max_i |e_i| (grey: tolerance)")
    axes[1].legend(fontsize=7)
    for ax in axes:
        ax.set_xlabel("t [s]")
    fig.tight_layout()
    with atomic_path(path) as tmp, tmp.open("wb") as fh:
        fig.savefig(fh, format="png", dpi=110)
    plt.close(fig)
    return path
