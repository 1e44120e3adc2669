"""``hanes sweep --cluster``: every run one task of a Dask distributed scheduler.

``--cluster local[:N]`` starts a ``LocalCluster`` of N single-threaded worker processes on
127.0.0.1 (to try it on one machine); ``tcp://HOST:PORT`` or ``tls://HOST:PORT`` is a
scheduler started with ``dask scheduler`` and workers started with ``dask worker ADDRESS
--nthreads 1`` on any machine that has HANES installed.

No shared file system is assumed: a task carries the scenario's text, runs in a temporary
directory of its worker (engine ``simulate`` in the worker process, engine ``run`` as a
``hanes run`` with its own embedded router on that machine's loopback) and returns the
files the run wrote; the client writes them into ``DIR/runs/<name>/`` as a local sweep
does, each run as it finishes (``as_completed``: a long campaign never holds every
trajectory).  ``--keep metrics`` returns ``metrics.json`` only.

Nothing lost, nothing run twice: a run's files land only when its task is complete (a
worker killed mid-run leaves nothing; the scheduler runs the task again elsewhere, up to
its ``allowed-failures``); a run that fails is a result (``status: failed``), not an
exception, so it is not retried; a client killed mid-campaign loses its tasks with it (the
scheduler releases them), and the same command again submits only the runs not yet in DIR.

``distributed`` is imported only here, and only for a sweep with ``--cluster``.
"""

from __future__ import annotations

import shutil
import tempfile
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hanes_agents.sweep.grid import Task

CONNECT_TIMEOUT_S = 10.0  # an unreachable scheduler is an error after this long
KEEP = ("all", "metrics")
TASK_PREFIX = "hanes-run"


@dataclass(frozen=True)
class ClusterSpec:
    """Where the runs go: ``local`` with ``workers`` processes, or a scheduler ``address``."""

    address: str | None  # None: a LocalCluster
    workers: int | None = None  # local: its worker processes (None: the engine's default)
    certs: Path | None = None  # tls://: the directory of ca.pem and dask-client.pem/.key (deploy/make-certs.sh --dask)

    @property
    def label(self) -> str:
        return self.address or f"local:{self.workers}"


def parse_cluster(text: str, certs: Path | None = None) -> ClusterSpec:
    """``local``, ``local:N``, ``tcp://HOST:PORT`` or ``tls://HOST:PORT`` (with ``certs``, the
    directory of ca.pem and dask-client.pem/.key); ValueError with why."""
    if text.startswith("local") and certs is not None:
        raise ValueError(f"{text!r}: --cluster-certs is for tls:// (a local cluster stays on 127.0.0.1)")
    if text == "local":
        return ClusterSpec(None)
    if text.startswith("local:"):
        n = text.partition(":")[2]
        if not n.isdigit() or int(n) < 1:
            raise ValueError(f"{text!r}: local:N takes a number of workers >= 1")
        return ClusterSpec(None, int(n))
    scheme, sep, rest = text.partition("://")
    if not sep or scheme not in ("tcp", "tls"):
        raise ValueError(f"{text!r}: expected local, local:N, tcp://HOST:PORT or tls://HOST:PORT")
    host, colon, port = rest.rpartition(":")
    if not colon or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"{text!r}: expected {scheme}://HOST:PORT with a port in 1..65535")
    if scheme == "tcp":
        if certs is not None:
            raise ValueError(f"{text!r}: --cluster-certs is for tls:// (a tcp:// scheduler has no TLS)")
        return ClusterSpec(text)
    if certs is None:
        raise ValueError(
            f"{text!r}: tls:// needs --cluster-certs DIR (ca.pem, dask-client.pem/.key: deploy/make-certs.sh --dask)"
        )
    missing = [f for f in ("ca.pem", "dask-client.pem", "dask-client.key") if not (certs / f).is_file()]
    if missing:
        raise ValueError(
            f"--cluster-certs {certs}: no {', '.join(missing)} (deploy/make-certs.sh DIR --dask makes them)"
        )
    return ClusterSpec(text, certs=certs)


def is_loopback(address: str) -> bool:
    host = address.partition("://")[2].rpartition(":")[0].strip("[]")
    return host in ("localhost", "::1") or host.startswith("127.")


# -- in the worker ----------------------------------------------------------------------------


def run_task(
    engine: str,
    scenario_name: str,
    scenario_text: bytes,
    overrides: list[str],
    keep: str,
    options: dict[str, Any],
) -> dict[str, Any]:
    """One run on a worker, in a temporary directory: ``{"result": ..., "files": {name: bytes}}``.

    ``result`` is what the local engines return (status, returncode, elapsed_s, stderr_tail),
    with the worker's address; ``files`` the run's outputs (``keep = "metrics"``: metrics.json only).
    """
    from hanes_agents.sweep.runs import RunEngine, one_blas_thread, simulate_one

    one_blas_thread()  # as the local pool's workers (a worker without a nanny keeps the default)
    with tempfile.TemporaryDirectory(prefix="hanes-task-") as tmp:
        root = Path(tmp)
        scenario = root / scenario_name
        scenario.write_bytes(scenario_text)
        out = root / "out"
        out.mkdir()
        if engine == "simulate":
            res = simulate_one(str(scenario), overrides, str(out), options.get("allow_unstable", False))
        else:
            run = RunEngine(
                scenario,
                1,
                options.get("agents_per_process", 1),
                options.get("timeout"),
                options["watchdog"],
                options.get("allow_unstable", False),
            )
            res = run.run_one(Task("task", (), 0, overrides, out, ""))
        files = {
            str(p.relative_to(out)): p.read_bytes()
            for p in sorted(out.rglob("*"))
            if p.is_file() and (keep == "all" or p.name == "metrics.json")
        }
    res["worker"] = _worker_address()
    return {"result": res, "files": files}


def _worker_address() -> str | None:
    try:
        from distributed import get_worker

        return str(get_worker().address)
    except (ImportError, ValueError):
        return None


# -- in the client ----------------------------------------------------------------------------


def land(task: Task, files: dict[str, bytes], scenario_arg: str) -> None:
    """Write a finished task's files into its run directory, whole or not at all (a staging
    directory renamed into place); ``metrics.json`` names the scenario as the sweep was given it."""
    import json

    stage = task.dir.with_name(task.dir.name + ".landing")
    shutil.rmtree(stage, ignore_errors=True)
    stage.mkdir(parents=True)
    for name, data in files.items():
        path = stage / name
        path.parent.mkdir(parents=True, exist_ok=True)
        body = data
        if name == "metrics.json":
            m = json.loads(data)
            if isinstance(m, dict) and "scenario_file" in m:
                m["scenario_file"] = scenario_arg  # not the worker's temporary copy
            body = (json.dumps(m, indent=2) + "\n").encode()
        path.write_bytes(body)
    shutil.rmtree(task.dir, ignore_errors=True)
    stage.replace(task.dir)


class ClusterEngine:
    """The runs as tasks of a Dask scheduler (see the module docstring)."""

    def __init__(
        self,
        spec: ClusterSpec,
        engine: str,
        scenario: Path,
        keep: str,
        options: dict[str, Any],
        scenario_arg: str,
    ):
        self.spec, self.engine, self.scenario, self.keep, self.options = spec, engine, scenario, keep, options
        self.scenario_arg = scenario_arg  # the scenario as the sweep was given it (metrics.json says this)
        self.client: Any = None
        self.cluster: Any = None
        self.per_worker: dict[str, int] = {}

    def connect(self) -> None:
        """Start the local cluster or reach the scheduler; ConnectionError with a one-line why."""
        from distributed import Client, LocalCluster
        from distributed.versions import VersionMismatchWarning

        if self.spec.address is None:
            self.cluster = LocalCluster(
                n_workers=self.spec.workers or 1,
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                dashboard_address=None,
                silence_logs=40,
            )
            self.client = Client(self.cluster)
            return
        try:
            with warnings.catch_warnings():  # Dask's version table: _check_workers says what matters, in a line
                warnings.simplefilter("ignore", VersionMismatchWarning)
                self.client = Client(self.spec.address, timeout=CONNECT_TIMEOUT_S, security=self._security())
        except (OSError, TimeoutError) as exc:
            raise ConnectionError(
                f"cannot reach a Dask scheduler at {self.spec.address} within {CONNECT_TIMEOUT_S:g} s "
                f"({type(exc).__name__}: {exc})"
            ) from None
        self._check_workers()

    def _security(self) -> Any:
        """Mutual TLS with the deploy CA for ``tls://`` (None for tcp://)."""
        if self.spec.certs is None:
            return None
        from distributed.security import Security

        d = self.spec.certs
        return Security(
            tls_ca_file=str(d / "ca.pem"),
            tls_client_cert=str(d / "dask-client.pem"),
            tls_client_key=str(d / "dask-client.key"),
            require_encryption=True,
        )

    def _check_workers(self) -> None:
        """At least one worker, and HANES importable on every one: a worker without it does not
        fail a task, it dies unpickling it (and the campaign would wait for ever)."""
        import importlib.metadata

        try:
            self.client.wait_for_workers(1, timeout=CONNECT_TIMEOUT_S)
        except TimeoutError:
            raise ConnectionError(
                f"the scheduler at {self.spec.address} has no workers after {CONNECT_TIMEOUT_S:g} s "
                "(start them with `dask worker ADDRESS --nthreads 1`)"
            ) from None
        # a standard-library function, so that a worker without HANES can run it and say so
        found = self.client.run(importlib.metadata.version, "hanes", on_error="return")
        mine = importlib.metadata.version("hanes")
        lacking = sorted(w for w, v in found.items() if isinstance(v, BaseException))
        if lacking:
            raise ConnectionError(
                f"HANES is not installed on worker{'s' * (len(lacking) > 1)} {', '.join(lacking)} "
                "(install it in the worker's environment: pip install -e '.[cluster]')"
            )
        other = sorted(f"{w} ({v})" for w, v in found.items() if v != mine)
        if other:
            raise ConnectionError(f"workers run another HANES than this client's {mine}: {', '.join(other)}")

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()

    def execute(self, tasks: Sequence[Task], done: Callable[[Task, dict[str, Any]], None]) -> None:
        from distributed import as_completed

        if self.client is None:
            self.connect()
        text = self.scenario.read_bytes()
        futures = {}
        for t in tasks:
            # a client killed while landing a run left its staging directory: never a result
            shutil.rmtree(t.dir.with_name(t.dir.name + ".landing"), ignore_errors=True)
            f = self.client.submit(
                run_task,
                self.engine,
                self.scenario.name,
                text,
                t.overrides,
                self.keep,
                self.options,
                key=f"{TASK_PREFIX}-{t.fingerprint[:16]}-{t.name}",
                pure=False,
            )
            futures[f] = t
        ac = as_completed(futures)
        try:
            for f in ac:
                t = futures.pop(f)
                try:
                    out = f.result()
                except Exception as exc:  # the task itself could not run: said once, the campaign stops
                    raise TaskError(t, exc, self._erred_on(f.key)) from None
                finally:
                    f.release()
                res = out["result"]
                if out["files"]:
                    land(t, out["files"], self.scenario_arg)
                else:
                    t.dir.mkdir(parents=True, exist_ok=True)
                worker = res.get("worker") or "?"
                self.per_worker[worker] = self.per_worker.get(worker, 0) + 1
                done(t, res)
        finally:
            for f in futures:
                f.cancel()

    def _erred_on(self, key: str) -> str | None:
        """The worker a task erred on, from the scheduler."""

        def where(dask_scheduler: Any, key: str = key) -> str | None:
            ts = dask_scheduler.tasks.get(key)
            return next(iter(ts.erred_on), None) if ts is not None and ts.erred_on else None

        try:
            return self.client.run_on_scheduler(where)
        except Exception:  # the scheduler may be gone: the message says less, nothing worse
            return None

    def status(self) -> str:
        """``running 2; per worker: 127.0.0.1:4120 5, ...`` for the progress line."""
        try:
            running = sum(len(v) for v in self.client.processing().values())
        except Exception:  # the scheduler is busy or gone: the line says less
            running = 0
        per = ", ".join(f"{w.rpartition('//')[2]} {n}" for w, n in sorted(self.per_worker.items()))
        return f"running {running}" + (f"; per worker: {per}" if per else "")


class TaskError(Exception):
    """A task raised instead of returning a run's result: HANES missing on a worker, or a bug."""

    def __init__(self, task: Task, exc: BaseException, worker: str | None):
        self.task, self.exc, self.worker = task, exc, worker
        where = f" on worker {worker}" if worker else ""
        hint = ""
        if isinstance(exc, ModuleNotFoundError | ImportError):
            hint = " (is HANES installed on that worker? `pip install hanes` in the worker's environment)"
        super().__init__(f"run {task.name}{where}: {type(exc).__name__}: {exc}{hint}")
