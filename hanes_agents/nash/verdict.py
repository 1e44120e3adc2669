"""What the network-loop check proves about a scenario: one of four verdicts, with its condition.

* ``proven``: a sufficient condition holds, and :attr:`Verdict.condition` names it.  Here:
  the loop the agents run is exactly a linear map whose spectral radius is below 1 —
  broadcasting every step (the sampled loop), or the periodic rule's synchronous
  broadcasts every h steps (``T_h``, :mod:`.held_loop`, with the model prediction when it
  is on), or the static rule checked every step with a verified Lyapunov certificate of
  its piecewise-linear loop (:mod:`.triggered_loop`: practical stability, to a ball of the
  floor's size), and the scenario has no faults (nothing changes that loop).  The hybrid jumps,
  resets of the state, are outside the condition, and the condition says so.
* ``necessary only``: every check passed, but the loop that runs is not the one checked —
  an event-triggered rule without a certificate (``T_h`` at its minimum inter-event time is
  what it runs when it fires at every chance; it may stay silent longer), or faults (delays, losses, outages,
  process faults change the loop).  Nothing is proven.
* ``unstable``: a check failed (refused with exit 2 unless ``--allow-unstable``).
* ``unknown``: the check could not decide (ARPACK did not converge on a component too
  large for a dense solve).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from hanes_agents.nash.stability import NetworkStability
from hanes_agents.nash.strategy import Strategy
from hanes_agents.nash.triggered_loop import StaticCertificate, scenario_certificate
from hanes_agents.scenario import Scenario

VERDICTS = ("proven", "necessary only", "unstable", "unknown")


@dataclass(frozen=True)
class Verdict:
    verdict: str  # one of VERDICTS
    condition: str  # what holds (proven), what was checked and why it is not enough, or what failed
    figures: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {"verdict": self.verdict, "condition": self.condition, "figures": self.figures}


def critic_verdict() -> Verdict:
    """Critic gains: no fixed profile runs, so there is no loop to check before the run."""
    return Verdict("unknown", "critic gains are learnt online: there is no fixed profile to check before the run")


def scenario_verdict(sc: Scenario, ns: NetworkStability, strategy: Strategy, search: bool = False) -> Verdict:
    """The verdict of ``ns`` for ``strategy`` as ``sc`` runs it, with the static rule's certificate
    where one applies (``search``: also sigma*, by bisection: what ``hanes validate`` prints)."""
    cert = scenario_certificate(sc, strategy, search=search) if ns.unknown is None else None
    return network_verdict(sc, ns, cert)


def network_verdict(sc: Scenario, ns: NetworkStability, cert: StaticCertificate | str | None = None) -> Verdict:
    """The verdict of the network-loop check ``ns`` (:func:`~.stability.scenario_network`) on ``sc``;
    ``cert``: the static rule's certificate (:func:`~.triggered_loop.scenario_certificate`), or why
    there is none (None: not computed)."""
    figures: dict[str, Any] = {
        "max_re": float(ns.rightmost.real),
        "rho_sampled": ns.rho,
        "hold": ns.hold,
        "rho_hold": ns.rho_hold,
        "method": ns.method,
    }
    if ns.unknown is not None:
        return Verdict("unknown", ns.unknown, {"method": ns.method})
    problem = ns.problem([a.id for a in sc.agents])
    if problem is not None:
        return Verdict("unstable", problem, figures)
    tr = sc.trigger
    pred = " with the model prediction" if tr.predict == "model" else ""
    if tr.rule == "periodic" and ns.hold == 1:
        loop = f"every agent broadcasts every step: the sampled loop's spectral radius {ns.rho:.6g} < 1"
    elif tr.rule == "periodic" and tr.period > sc.steps:
        return Verdict(
            "necessary only",
            f"{ns.hold_why}: every agent broadcasts once, at step 0; the one-period map T_{ns.hold} has spectral "
            f"radius {ns.rho_hold:.6g} < 1, which proves nothing about the run in between",
            figures,
        )
    elif tr.rule == "periodic":
        loop = (
            f"synchronous broadcasts every {ns.hold} steps ({ns.hold_why}){pred}: the exact period map T_{ns.hold} "
            f"has spectral radius {ns.rho_hold:.6g} < 1"
        )
    elif isinstance(cert, StaticCertificate) and cert.proven:
        figures["certificate"] = cert.as_dict()
        star = f", sigma* = {cert.sigma_star:.3g}" if cert.sigma_star is not None else ""
        loop = (
            f"trigger.rule = 'static' checked every step{pred}: a quadratic Lyapunov function (its matrix "
            f"inequalities checked by eigenvalues) falls on every one of the {2**sc.N} firing patterns of the held loop at sigma = {tr.sigma:g}{star} "
            f"(Heemels, Donkers & Teel 2013): practically stable, to a ball proportional to floor = {tr.floor:g}, "
            f"with at least {cert.miet_steps} step{'s' * (cert.miet_steps != 1)} between two broadcasts of one agent"
        )
    else:
        at = (
            f"T_{ns.hold} (broadcasts at every chance{pred}) has spectral radius {ns.rho_hold:.6g} < 1"
            if ns.hold > 1
            else (f"the every-step loop has spectral radius {ns.rho:.6g} < 1")
        )
        if isinstance(cert, StaticCertificate):  # searched, and none at this sigma
            figures["certificate"] = cert.as_dict()
            star = "" if cert.sigma_star is None else f" (sigma* = {cert.sigma_star:.3g}, the largest sigma with one)"
            why = f"no Lyapunov certificate found at sigma = {tr.sigma:g}{star}"
        else:
            why = cert or "an agent may stay silent longer and hold older values"
        return Verdict(
            "necessary only",
            f"trigger.rule = {tr.rule!r}: {at}, but {why}; nothing is proven for the event-triggered loop",
            figures,
        )
    if not sc.faults.is_perfect:
        return Verdict(
            "necessary only",
            f"{loop}; but the scenario's faults (link delays or losses, outages, process faults) change the loop that runs",
            figures,
        )
    jumps = "; the hybrid jumps are outside this condition" if sc.hybrid.enabled else ""
    return Verdict("proven", f"{loop} (the continuous loop's max Re {ns.rightmost.real:+.4g}){jumps}", figures)
