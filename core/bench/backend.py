"""Where the independent pieces of a sweep or an evaluation run: here, or as Ray tasks.

``ppa ablate`` (one piece per sweep point) and ``ppa evaluate`` (one piece per PW-Net training
and its episodes) hand their pieces to a backend and write each result themselves, in the
driver, as it arrives (temp file, then rename). A backend only computes: nothing it runs
writes to the result store, so a task that Ray retries after its worker died cannot leave a
second record, and a run can stop on one backend and resume on the other.

* :class:`LocalBackend` (``--backend local``, the default): in this process one piece after
  another, or in ``workers`` spawned processes.
* :class:`RayBackend` (``--backend ray``): one Ray task per piece, declaring ``cpus`` CPUs
  (and ``gpus`` GPUs) per task; ``--address`` joins a running cluster (``ray start --head``;
  ``auto`` finds the one on this machine), without it a local Ray instance is started and
  shut down at the end. Ray is an optional extra (``pip install -e '.[ray]'``), imported only
  here and only when chosen. A task whose worker dies is rerun (``max_retries``).

Every piece runs with ``core.threads.set_threads(cpus)``: the threads a task uses are the CPUs
it declared. A piece's function must be a module-level function (it is pickled to workers) and
must return JSON-able data; an exception it raises is reported, not retried.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import socket
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from core.errors import PPAError

BACKENDS = ("local", "ray")
RAY_MISSING = "install the ray extra: pip install -e '.[ray]'"


@dataclass(frozen=True)
class Resources:
    """What one task declares (and, for CPUs, the threads it runs with)."""

    cpus: int = 1
    gpus: float = 0.0


@dataclass
class Outcome:
    """One piece's result: ``value`` when it finished, else ``error`` (one line)."""

    index: int
    value: Any = None
    error: str | None = None


def run_piece(fn: Callable[[Any], Any], item: Any, cpus: int) -> Any:
    """Run ``fn(item)`` on ``cpus`` threads (what every backend runs, in whichever process).

    numba is imported first: its thread pool, launched on first use after ``set_threads``,
    would otherwise reset torch's intra-op threads to the machine's core count.
    """
    from core.threads import set_threads

    try:
        import numba  # noqa: F401
    except ImportError:  # pragma: no cover - numba is a dependency
        pass
    set_threads(cpus)
    return fn(item)


def _guarded(args: tuple[Callable[[Any], Any], Any, int]) -> tuple[Any, str | None]:
    fn, item, cpus = args
    try:
        return run_piece(fn, item, cpus), None
    except Exception as e:  # reported with the others at the end; finished pieces are stored
        return None, f"{type(e).__name__}: {e}"


class LocalBackend:
    """This machine: in this process (``workers=1``) or ``workers`` spawned processes."""

    name = "local"

    def __init__(self, workers: int = 1):
        self.workers = max(1, int(workers))

    def describe(self, resources: Resources) -> dict[str, Any]:
        """What is recorded in each result (``backend``)."""
        return {"name": self.name, "workers": self.workers, "cpus_per_task": resources.cpus}

    def map_unordered(self, fn: Callable[[Any], Any], items: Sequence[Any],
                      resources: Resources) -> Iterator[Outcome]:
        """Run ``fn`` on every item; yield each :class:`Outcome` as it is done."""
        jobs = [(fn, item, resources.cpus) for item in items]
        if self.workers == 1 or len(jobs) <= 1:
            for i, job in enumerate(jobs):
                value, err = _guarded(job)
                yield Outcome(i, value, err)
            return
        # spawned, not forked: no worker inherits a parent's torch thread pool
        with cf.ProcessPoolExecutor(min(self.workers, len(jobs)),
                                    mp_context=mp.get_context("spawn")) as pool:
            futs = {pool.submit(_guarded, job): i for i, job in enumerate(jobs)}
            for fut in cf.as_completed(futs):
                value, err = fut.result()
                yield Outcome(futs[fut], value, err)

    def close(self) -> None:
        """Nothing to release."""


def import_ray():
    """The ``ray`` module, or a :class:`PPAError` saying how to install it."""
    try:
        import ray
    except ImportError:
        raise PPAError(f"--backend ray needs Ray, which is not installed: {RAY_MISSING}") from None
    return ray


def check_address(address: str, timeout: float = 3.0) -> None:
    """Refuse, in a few seconds, an ``--address`` HOST:PORT where nothing listens.

    ``auto`` (the cluster ``ray start`` left on this machine) is checked by Ray itself.
    """
    if address == "auto":
        return
    hostport = address.removeprefix("ray://")
    host, sep, port = hostport.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise PPAError(f"--address {address!r} is not HOST:PORT (e.g. 10.0.0.5:6379, "
                       "ray://head:10001) or auto")
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as e:
        raise PPAError(f"--address {address}: no Ray cluster answers there ({e}); start one "
                       "with `ray start --head` or check the head's address and port") from None


class RayBackend:
    """One Ray task per piece, on a running cluster (``address``) or a local Ray instance."""

    name = "ray"

    def __init__(self, address: str | None = None, max_retries: int = 3,
                 runtime_env: dict[str, Any] | None = None):
        self.ray = import_ray()
        self.address = address
        self.max_retries = int(max_retries)
        self._started = False
        if address is not None:
            check_address(address)
        if self.ray.is_initialized():  # a caller (a test, a notebook) brought its own
            return
        try:
            # "local": a fresh instance even where `ray start` left one (join it with auto)
            self.ray.init(address=address or "local", include_dashboard=False, log_to_driver=False,
                          runtime_env=runtime_env, configure_logging=False)
        except (ConnectionError, RuntimeError, ValueError) as e:
            where = f"at {address}" if address else "on this machine"
            raise PPAError(f"cannot start or join a Ray cluster {where}: "
                           f"{str(e).splitlines()[0] if str(e) else type(e).__name__}") from None
        self._started = True

    def cluster_gpus(self) -> float:
        """GPUs the cluster has in all (0 where it has none)."""
        return float(self.ray.cluster_resources().get("GPU", 0.0))

    def describe(self, resources: Resources) -> dict[str, Any]:
        """What is recorded in each result (``backend``)."""
        res = self.ray.cluster_resources()
        return {"name": self.name, "address": self.address, "ray": self.ray.__version__,
                "cpus_per_task": resources.cpus, "gpus_per_task": resources.gpus,
                "max_retries": self.max_retries, "cluster_cpus": res.get("CPU", 0.0),
                "cluster_gpus": res.get("GPU", 0.0),
                "nodes": sum(1 for n in self.ray.nodes() if n.get("Alive"))}

    def map_unordered(self, fn: Callable[[Any], Any], items: Sequence[Any],
                      resources: Resources) -> Iterator[Outcome]:
        """Submit one task per item; yield each :class:`Outcome` as its task finishes."""
        ray = self.ray
        biggest = max((n.get("Resources", {}).get("CPU", 0.0) for n in ray.nodes()
                       if n.get("Alive")), default=0.0)
        if resources.cpus > biggest:
            raise PPAError(f"--threads {resources.cpus}: each Ray task declares that many CPUs, "
                           f"but the largest node of the cluster has {biggest:g}")
        if resources.gpus > 0 and self.cluster_gpus() == 0:
            raise PPAError(f"--gpus-per-task {resources.gpus:g}: the Ray cluster has no GPU")
        remote = ray.remote(run_piece).options(
            num_cpus=resources.cpus, num_gpus=resources.gpus, max_retries=self.max_retries,
            retry_exceptions=False)  # a worker's death is retried, a Python error is reported
        pending = {remote.remote(fn, item, resources.cpus): i for i, item in enumerate(items)}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            ref = ready[0]
            i = pending.pop(ref)
            try:
                yield Outcome(i, ray.get(ref))
            except ray.exceptions.RayTaskError as e:  # fn raised: its own exception, one line
                cause = e.cause if getattr(e, "cause", None) is not None else e
                yield Outcome(i, error=f"{type(cause).__name__}: {str(cause).splitlines()[0] if str(cause) else ''}")
            except ray.exceptions.RayError as e:  # the worker died more than max_retries times
                yield Outcome(i, error=f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}")

    def close(self) -> None:
        """Shut down the Ray instance this backend started (a joined cluster stays up)."""
        if self._started:
            self.ray.shutdown()
            self._started = False


def check_backend(name: str, address: str | None = None, max_retries: int = 3) -> None:
    """Refuse an unknown ``--backend``, ``--address`` without Ray, a missing Ray, bad retries."""
    if name not in BACKENDS:
        raise PPAError(f"unknown --backend {name!r}; choose one of {', '.join(BACKENDS)}")
    if name == "local":
        if address is not None:
            raise PPAError("--address joins a Ray cluster: it needs --backend ray")
        return
    if isinstance(max_retries, bool) or not isinstance(max_retries, int) or max_retries < 0:
        raise PPAError(f"--max-retries must be a whole number >= 0, got {max_retries!r}")
    import_ray()
    if address is not None:
        check_address(address)


def make_backend(name: str, address: str | None = None, workers: int = 1,
                 max_retries: int = 3) -> LocalBackend | RayBackend:
    """The backend ``--backend name`` (``--address`` only with ``ray``)."""
    check_backend(name, None if name == "ray" else address, max_retries)
    if name == "local":
        return LocalBackend(workers)
    return RayBackend(address, max_retries)  # checks the address


def check_gpus(gpus: float | None) -> None:
    """Refuse a negative ``--gpus-per-task``."""
    if gpus is not None and (gpus < 0 or gpus != gpus):
        raise PPAError(f"--gpus-per-task must be >= 0, got {gpus}")
