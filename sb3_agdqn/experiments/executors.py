"""
Where the runs of ``compare`` and ``ceiling`` execute: this process, local processes, or tasks of Ray.

- ``local`` (the default): ``workers=1`` runs them one after the other in this process; more run them in
  that many spawned processes of this machine, which exit when this process dies (a killed study leaves no run
  going on; each resumes from its checkpoint at the next invocation).
- ``ray``: every run is a Ray task asking for one CPU; at most ``workers`` are submitted at a time. Without an
  address ``ray.init()`` starts a local Ray instance for the command (and stops it at its end); ``address``
  (``auto``, ``HOST:PORT`` or ``ray://HOST:PORT``) joins an existing cluster, whose nodes then need this
  project installed and the output folder mounted at the same path (a shared file system). Ray does not retry
  a task whose worker or node died (``max_retries=0``): that run is reported as crashed, and the next invocation
  resumes it from its last checkpoint. A Ray session already open in this process (``ray.init`` called
  before) is used as it is.
"""

import contextlib
import os
import socket
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from types import ModuleType
from typing import Any

BACKENDS = ("local", "ray")
RAY_INSTALL = 'pip install -e ".[ray]"'
CONNECT_TIMEOUT_S = 5.0  # for the reachability check of --address
PARENT_POLL_S = 1.0  # how often a local worker checks that the process that started it still runs


class BackendError(ValueError):
    """Bad backend input: Ray missing, an unreachable or malformed ``--address``, a bad worker count."""


@dataclass(frozen=True)
class Crashed:
    """
    A task whose process or node died before it returned (Ray's ``WorkerCrashedError``, ``NodeDiedError``, ...).

    :param error: Ray's error, as text
    """

    error: str


def import_ray() -> ModuleType:
    """Ray, or a :class:`BackendError` that says how to install it."""
    try:
        import ray
    except ImportError as error:
        raise BackendError(f"--backend ray needs Ray, which is not installed ({error}): {RAY_INSTALL}") from None
    return ray


def resolve_backend(backend: str | None, address: str | None) -> str:
    """
    The backend to use: ``--address`` implies ``ray``; ``local`` with an address is an error.

    :param backend: ``local``, ``ray`` or ``None`` (not given)
    :param address: the ``--address`` value or ``None``
    """
    if backend is not None and backend not in BACKENDS:
        raise BackendError(f"--backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if address is not None:
        if backend == "local":
            raise BackendError(f"--address {address} is the address of a Ray cluster: use it with --backend ray "
                               f"(or leave --backend out), not with --backend local")
        return "ray"
    return backend or "local"


def check_backend(backend: str, workers: int, address: str | None = None) -> None:
    """
    Refuse bad input before anything runs: an unknown backend, ``workers < 1``, Ray missing, an address without
    Ray, a malformed or unreachable address.

    :param backend: ``local`` or ``ray``
    :param workers: runs at a time
    :param address: the Ray cluster or ``None``
    :raises BackendError: saying which and why
    """
    if backend not in BACKENDS:
        raise BackendError(f"--backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if workers < 1:
        raise BackendError(f"--workers must be >= 1, got {workers}")
    if backend == "local":
        if address is not None:
            resolve_backend(backend, address)  # raises
        return
    ray = import_ray()
    if address is not None and not ray.is_initialized():
        check_address(address)


def check_address(address: str, timeout: float = CONNECT_TIMEOUT_S) -> None:
    """
    Refuse a malformed or unreachable Ray address before Ray waits on it (it retries for minutes).

    :param address: ``auto``, ``HOST:PORT`` or ``ray://HOST:PORT``
    :param timeout: seconds to wait for a TCP connection to ``HOST:PORT``
    :raises BackendError: naming the address and why
    """
    if address == "auto":
        return  # Ray looks for a running instance itself and says so when there is none
    host, _, port = address.removeprefix("ray://").rpartition(":")
    host = host.strip("[]")  # [::1]:6379
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise BackendError(f"--address must be auto, HOST:PORT or ray://HOST:PORT, got {address!r}")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout):
            pass
    except OSError as error:
        raise BackendError(f"--address {address}: no Ray cluster reachable there ({error}); start one with "
                           f"`ray start --head` and pass the address it prints, or leave --address out to "
                           f"start a local instance") from None


@contextlib.contextmanager
def ray_session(address: str | None = None) -> Iterator[ModuleType]:
    """
    A Ray session for the duration of the block: the open one, else a new one (stopped at the end).

    :param address: ``None`` (a local instance), ``auto``, ``HOST:PORT`` or ``ray://HOST:PORT``
    :raises BackendError: Ray missing, or the address malformed or unreachable
    """
    ray = import_ray()
    if ray.is_initialized():
        yield ray
        return
    if address is not None:
        check_address(address)
    try:
        ray.init(address=address, include_dashboard=False)
    except ConnectionError as error:
        raise BackendError(f"--address {address}: could not connect to a Ray cluster ({error})") from None
    try:
        yield ray
    finally:
        ray.shutdown()


def run_calls(
    function: Callable[..., Any], calls: Sequence[tuple[Any, ...]], workers: int = 1, backend: str = "local",
    address: str | None = None, cpus_per_call: int = 1,
) -> Iterator[tuple[int, Any]]:
    """
    Call ``function(*call)`` for every call, at most ``workers`` at a time, on the backend (module docstring).

    :param function: a module-level function (it is pickled by reference into the worker processes)
    :param calls: its argument tuples
    :param workers: calls at a time (>= 1)
    :param backend: ``local`` or ``ray``
    :param address: the Ray cluster (``ray`` only; ``None``: a local instance)
    :param cpus_per_call: ``ray`` only: the CPUs each task reserves (its torch threads)
    :return: ``(index of the call, result)`` in the order they finish; with ``ray`` the result of a task
        whose process died is a :class:`Crashed`. An exception ``function`` raises is raised here.
    """
    check_backend(backend, workers, address)
    if backend == "ray":
        yield from _ray_calls(function, calls, workers, address, cpus_per_call)
    elif workers == 1:
        for index, call in enumerate(calls):
            yield index, function(*call)
    elif calls:
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"), initializer=exit_with_parent,
                                 initargs=(os.getpid(),)) as pool:
            futures = {pool.submit(function, *call): index for index, call in enumerate(calls)}
            for future in as_completed(futures):
                yield futures[future], future.result()


def exit_with_parent(parent_pid: int, poll_s: float = PARENT_POLL_S) -> None:
    """
    In a local worker: a daemon thread ends this process once ``parent_pid`` is no longer its parent. Otherwise a
    killed study's workers would train on, and take the queued runs the pool had already handed them.

    :param parent_pid: the pid of the process that started the pool
    :param poll_s: seconds between checks
    """

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(poll_s)
        os._exit(1)  # as a kill would: the run resumes from its last checkpoint

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def _ray_calls(
    function: Callable[..., Any], calls: Sequence[tuple[Any, ...]], workers: int, address: str | None,
    cpus_per_call: int = 1,
) -> Iterator[tuple[int, Any]]:
    if not calls:
        return
    with ray_session(address) as ray:
        from ray.exceptions import RayTaskError

        largest = max((node["Resources"].get("CPU", 0) for node in ray.nodes() if node.get("Alive")), default=0)
        if cpus_per_call > largest:  # Ray would wait for such a node for ever
            raise BackendError(f"--threads {cpus_per_call}: no node of the Ray cluster has that many CPUs (the "
                               f"largest has {largest:g}); lower --threads to at most {largest:g}")
        # As many CPUs per task as it runs threads (Ray sets OMP_NUM_THREADS from num_cpus); no retries: a run
        # whose worker died is resumed by the next invocation, from its checkpoint.
        task = ray.remote(num_cpus=cpus_per_call, max_retries=0)(function)
        waiting = list(enumerate(calls))[::-1]
        pending: dict[Any, int] = {}
        while waiting or pending:
            while waiting and len(pending) < workers:
                index, call = waiting.pop()
                pending[task.remote(*call)] = index
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                index = pending.pop(ref)
                try:
                    yield index, ray.get(ref)
                except RayTaskError as error:  # the function raised: raise its exception here
                    raise error.as_instanceof_cause() from None
                except ray.exceptions.RayError as error:  # its process or node died
                    yield index, Crashed(f"{type(error).__name__}: {error}")
