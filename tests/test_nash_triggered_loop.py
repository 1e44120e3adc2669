"""The static rule's certificate (hanes_agents/nash/triggered_loop.py) against closed forms and the engine."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hanes_agents.nash import (
    TriggeredLoop,
    network_verdict,
    scenario_certificate,
    scenario_network,
    solve,
    static_certificate,
)
from hanes_agents.scenario import load_scenario_text
from hanes_agents.simulate import simulate

ROOT = Path(__file__).resolve().parents[1]


def _scalar_loop() -> TriggeredLoop:
    """x+ = x - 0.6 x_hat, fire when |x - x_hat| > sigma |x| + floor: a loop whose controller
    acts on its own held state (the classical event-triggered loop, in the certificate's terms)."""
    one = lambda v: np.array([[v]])  # noqa: E731
    return TriggeredLoop(F=one(1.0), G=one(-0.6), Psi=one(1.0), C=one(1.0), D=one(0.0), N=1, n=1)


def _scalar_run(sigma: float, floor: float = 0.0, steps: int = 400) -> tuple[float, list[int]]:
    """The scalar loop as the rule runs it: |x| at the end, and the steps between broadcasts."""
    x, held, gaps, last = 1.0, 1.0, [], 0
    for k in range(steps):
        if abs(x - held) > sigma * abs(x) + floor:
            held, gaps, last = x, [*gaps, k - last], k
        x = x - 0.6 * held
    return abs(x), gaps


def test_the_certificate_is_sound_against_the_scalar_closed_form():
    """Closed form: after a broadcast x moves as (1 - 0.6 l) x_k; the rule fires at l = 1 for
    sigma < 1.5 (x shrinks by 0.4), at l = 2 for sigma < 6 (by -0.2), never for sigma >= 6
    (x drifts off linearly).  So the rule is stable exactly for sigma < 6; a certificate
    beyond that would be false."""
    loop = _scalar_loop()
    assert _scalar_run(5.9)[0] < 1e-100 and _scalar_run(6.1)[0] > 100  # the closed form, simulated
    for sigma in (6.1, 7.0, 20.0):
        assert not static_certificate(loop, sigma, 0.0, np.ones(2)).proven
    cert = static_certificate(loop, 0.5, 0.0, np.ones(2), search=True)
    assert cert.proven and cert.margin is not None and cert.margin < 0
    assert cert.sigma_star is not None and 0.5 <= cert.sigma_star < 6.0
    # measured: sigma* = 0.947, a sixth of the exact bound (one quadratic V for every state
    # the regions allow, not only those a trajectory visits)
    assert cert.sigma_star == pytest.approx(0.947, rel=0.1)
    # its guaranteed inter-event time is never longer than what the rule does
    for floor in (0.01, 0.1, 0.5):
        bound = static_certificate(loop, 0.0, floor, np.ones(2)).miet_steps
        assert bound is not None and 1 <= bound <= min(_scalar_run(0.0, floor)[1][1:])


def lf_constant(trigger: str) -> str:
    """leader_follower with a constant reference 0 (x_0' = A x_0 holds: xi is autonomous), no
    jumps, no events, and the given [trigger] body."""
    s = (ROOT / "scenarios" / "leader_follower.toml").read_text()
    s = re.sub(r"\[reference\].*?(?=\n\[hybrid\])", '[reference]\nkind = "constant"\nvalue = 0.0\n', s, flags=re.S)
    s = re.sub(r"\[trigger\].*?(?=\n\[\[events\]\])", "[trigger]\n" + trigger + "\n", s, flags=re.S)
    s = re.sub(r"\[\[events\]\].*?(?=\n\[metrics\])", "", s, flags=re.S)
    return s.replace("threshold = 1.0 ", "enabled = false\nthreshold = 1.0 ")


@pytest.mark.parametrize("predict", ["hold", "model"])
def test_the_certificate_holds_along_the_engines_trajectory(predict):
    """V(z) = z'Pz with z = [xi; xi_hat] rebuilt from the engine's states and broadcast
    instants: it falls by at least |m| |z|^2 (minus the floor's term) at every step, as the
    certificate claims, for the hold and for the model prediction."""
    sc = load_scenario_text(
        lf_constant(f'rule = "static"\nsigma = 0.5\nfloor = 1e-6\npredict = "{predict}"'), "lfc.toml"
    )
    st = solve(sc)
    cert = scenario_certificate(sc, st)
    assert not isinstance(cert, str) and cert.proven
    assert cert.P is not None and cert.margin is not None and cert.kappa is not None
    res = simulate(sc, st)
    x, bc = res.x[:, :, 0], res.broadcast
    Phi = np.exp(sc.agents[0].A[0, 0] * sc.dt)  # every agent's drift (scalar), what "model" moves x_hat along
    held, Z = x[0].copy(), []
    for k in range(len(x)):
        if predict == "model" and k > 0:
            held = Phi * held
        Z.append(np.concatenate([x[k], held]))  # the trigger's view: before this step's broadcasts
        held = np.where(bc[k], x[k], held)
    assert 30 < bc.sum() < 0.5 * bc.size  # the rule did hold values
    Z = np.array(Z)
    V = np.einsum("ka,ab,kb->k", Z, cert.P, Z)
    slack = cert.kappa * sc.trigger.floor**2 + 1e-9 * V[:-1]
    assert (V[1:] - V[:-1] <= cert.margin * np.sum(Z[:-1] ** 2, axis=1) + slack).all()


def test_sigma_far_above_sigma_star_is_not_proven_and_the_rule_stalls():
    """Six double integrators on a ring (tests/test_hybrid_trigger.py): at sigma = 2 nobody
    broadcasts after step ~1170 and the error stays at ~0.13; the verdict must not say proven.
    At sigma = 0.05 the certificate is found and the run converges."""
    from test_hybrid_trigger import ring_text

    out = {}
    for sigma in (2.0, 0.05):
        sc = load_scenario_text(ring_text(t_final=30.0).replace("sigma = 0.05", f"sigma = {sigma}"), "ring.toml")
        st = solve(sc)
        verdict = network_verdict(sc, scenario_network(sc, strategy=st), scenario_certificate(sc, st))
        res = simulate(sc, st)
        out[sigma] = verdict, float(np.abs(res.e_true[-1]).max()), int(np.flatnonzero(res.broadcast.any(axis=1))[-1])
    (v_hi, e_hi, last_hi), (v_lo, e_lo, _) = out[2.0], out[0.05]
    assert v_hi.verdict == "necessary only" and "no Lyapunov certificate found at sigma = 2" in v_hi.condition
    assert e_hi > 0.05 and last_hi < 0.5 * 3000  # stalled: silent for the second half, far from consensus
    assert v_lo.verdict == "proven" and "64 firing patterns" in v_lo.condition and e_lo < 0.01


def _validate(tmp_path: Path, trigger: str) -> tuple[dict, str]:
    f = tmp_path / "lfc.toml"
    f.write_text(lf_constant(trigger))
    p = subprocess.run(
        [sys.executable, "-m", "hanes_agents.cli", "validate", str(f), "--json"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout)["stability"], p.stderr


def test_validate_prints_sigma_star_and_warns_above_it(tmp_path):
    below, err = _validate(tmp_path, 'rule = "static"\nsigma = 0.2\nfloor = 1e-3')
    assert below["verdict"] == "proven" and "16 firing patterns" in below["condition"]
    star = below["figures"]["certificate"]["sigma_star"]
    assert 0.2 <= star < 3 and "warning" not in err
    above, err = _validate(tmp_path, 'rule = "static"\nsigma = 3\nfloor = 1e-3')
    assert above["verdict"] == "necessary only" and above["figures"]["certificate"]["sigma_star"] < 3
    assert "warning: trigger.sigma = 3 is above sigma*" in err
    # a minimum inter-event time forces silences the certificate does not cover
    timed, _ = _validate(tmp_path, 'rule = "static"\nsigma = 0.2\nfloor = 1e-3\nmiet = 0.05')
    assert timed["verdict"] == "necessary only" and "miet" in timed["condition"]
