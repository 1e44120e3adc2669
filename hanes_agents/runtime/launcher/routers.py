"""The launcher on an external router (``hanes router``): its session, and the router's outages."""

from __future__ import annotations

import sys
import time
from typing import Any

import zenoh

from hanes_agents.runtime.launcher.absence import Absence
from hanes_agents.runtime.launcher.children import zenoh_config_for
from hanes_agents.runtime.launcher.options import RunFailed, RunOptions
from hanes_bus.keys import RunKeys
from hanes_bus.liveliness import alive_now
from hanes_bus.session import client_config, open_session


class ExternalRouter:
    """The launcher's session as a client of routers started elsewhere."""

    def __init__(self, opts: RunOptions, run_id: str):
        self.opts, self.run_id = opts, run_id
        self.endpoint = ",".join(opts.connect)

    def __enter__(self) -> ExternalRouter:
        cfg = zenoh_config_for(self.opts.zenoh_config, "launcher", self.run_id)
        if cfg is not None and not cfg.exists():
            raise RunFailed(f"{cfg}: no such Zenoh config (from --zenoh-config {self.opts.zenoh_config})")
        try:
            self.session = open_session(client_config(list(self.opts.connect), lease_ms=self.opts.lease_ms, file=cfg))
        except Exception as exc:
            raise RunFailed(f"cannot reach the router at {self.endpoint}: {exc}") from None
        return self

    def __exit__(self, *_exc) -> None:
        self.session.close()


class RouterWatch:
    """Whether the launcher's session has a router; the outages so far.

    Each outage that ended waits in :attr:`untold` until the launcher tells it
    (``control/outage``, cached); the recorder puts it in the recording's ``/faults`` as the
    launcher saw it.  One that does not
    end is in ``metrics.json`` with ``returned: false``; the recorder sees that one itself.
    """

    def __init__(self, session: zenoh.Session, keys: RunKeys, endpoint: str, grace: float):
        self.session, self.keys, self.endpoint, self.grace = session, keys, endpoint, grace
        self.untold: list[dict[str, Any]] = []
        self.down_since: float | None = None
        self.down_wall = 0.0
        self.down_step = 0
        self.recover_until: float | None = None
        self.outages: list[dict[str, Any]] = []

    def down(self, absence: Absence, results: dict, step: int) -> bool:
        """Is the router away (or the agents still coming back)?  Fails the run after ``grace`` s.

        While it is down every liveliness token is reported gone; once it is back the
        agents' tokens are asked for again and those alive are no longer counted down.
        """
        now = time.monotonic()
        if self.session.info.routers_zid():
            if self.down_since is not None:
                outage = self._outage(now, step, returned=True)
                self.outages.append(outage)
                self.untold.append(outage)
                self.down_since = None
                self.recover_until = now + self.grace  # the agents reconnect at their own pace
            if self.recover_until is not None:
                alive = alive_now(self.session, self.keys, timeout=0.5)
                absence.down = [a for a in absence.down if a not in alive]
                if absence.unexplained(results) and now < self.recover_until:
                    return True
                self.recover_until = None
            return False
        if self.down_since is None:
            self.down_since, self.down_wall, self.down_step = now, time.time(), max(step, 0)
            print(
                f"hanes run: lost the Zenoh router at {self.endpoint}; waiting up to {self.grace:g} s for it",
                file=sys.stderr,
                flush=True,
            )
        if now - self.down_since > self.grace:
            self.outages.append(self._outage(now, step, returned=False))
            raise RunFailed(
                f"lost the Zenoh router at {self.endpoint} for more than {self.grace:g} s "
                f"(at about step {step + 1}; the agents went on in emergency mode)"
            )
        return True

    def _outage(self, now: float, step: int, returned: bool) -> dict[str, Any]:
        """The outage under way: from when and which step (the slowest agent's, as last
        reported), for how long, and whether the router came back."""
        assert self.down_since is not None
        return {
            "down_s": now - self.down_since,
            "wall": self.down_wall,
            "step": self.down_step,
            "to_step": max(step, self.down_step),
            "returned": returned,
        }
