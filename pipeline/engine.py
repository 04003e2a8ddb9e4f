"""Many independent runs on Ray: one task per source or per run, the driver keeps every result.

:func:`connect` joins a Ray cluster for the duration of a ``with`` block:

* no address (and no ``RAY_ADDRESS``): ``ray.init()`` starts a local cluster on
  this machine's cores (``workers`` of them at most), **bound to the loopback
  interface only**: the node's address is 127.0.0.1, so its gRPC servers
  (GCS, raylet, object manager, workers) listen on 127.0.0.1 alone, and the
  dashboard is off.  Nothing to set up; the cluster ends with the block.
* ``address="HOST:PORT"`` (or ``RAY_ADDRESS``): joins that cluster's head; the
  project's packages (:data:`PACKAGES`) go to the workers through Ray's runtime
  environment (``py_modules``), so every node runs the driver's code.  The
  nodes need microservo's dependencies installed (``pip install`` of the
  project, or the same image).

:func:`run_tasks` runs ``fn(*args)`` as one Ray task per item and hands each
result to the driver's ``on_result`` as soon as it arrives (the driver writes
every output file); a tqdm bar counts finished tasks.  At most ``workers``
tasks are in flight.  A task whose worker process dies (killed, out of
memory, node lost) is retried up to ``retries`` times by Ray; an exception
the task raises is not retried (the same input fails the same way) and is
handed over as a :class:`TaskFailed` result.  Ctrl-C stops the loop: the
items not yet submitted never run, and the tasks in flight (at most
``workers``) end with the job when :func:`connect`'s block shuts Ray down
(``ray.cancel`` of a task whose reply is on its way can abort the driver in
Ray 2.61: "Tried to complete task that was not pending"); every result handed
over before stays as it was written.

The results do not depend on the engine: a task is a plain function of its
arguments, and ``[fn(*a) for a in items]`` gives the same values.
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from microservo.errors import MicroservoError

__all__ = ["PACKAGES", "TaskFailed", "connect", "run_tasks"]

#: The project's packages shipped to a cluster's workers (runtime environment ``py_modules``).
PACKAGES = ("microservo", "pipeline", "calibration", "synth_images", "microservo_data")
#: Files left out of the shipped packages (compiled caches: each node builds its own).
_EXCLUDES = ["__pycache__", "*.pyc", "*.nbi", "*.nbc"]


@dataclass(frozen=True)
class TaskFailed:
    """What a task raised instead of returning: its exception's type name and message, and the worker's traceback."""

    error: str
    traceback: str

    def __str__(self) -> str:
        return self.error


@contextlib.contextmanager
def connect(address: str | None = None, *, workers: int | None = None) -> Iterator[str]:
    """Join (or start) a Ray cluster for the block; yields a one-line description of it.

    Parameters
    ----------
    address : str, optional
        ``HOST:PORT`` of a running cluster's head (``ray start --head``);
        default ``RAY_ADDRESS`` from the environment, else a local cluster.
    workers : int, optional
        The local cluster's CPUs (default: this machine's cores).  Ignored
        when joining a cluster (:func:`run_tasks` caps the tasks in flight).

    When Ray is already initialised in this process (a notebook, a test
    session), that connection is used and left open.
    """
    if workers is not None and workers < 1:
        raise ValueError(f"--workers: expected a count >= 1, got {workers}")
    address = address or os.environ.get("RAY_ADDRESS") or None
    if address is None or address.rsplit(":", 1)[0].strip("[]") in ("127.0.0.1", "localhost", "::1"):
        # ray.init turns a loopback address into the machine's routable one unless Ray
        # treats this as a single-machine platform (its setting for macOS and Windows)
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    try:
        import ray
    except ImportError:
        raise MicroservoError("batch and sweep run on Ray, which is not installed: pip install -e '.[ray]'") from None

    if address is not None:
        _check_reachable(address)
    if ray.is_initialized():
        yield _describe(ray)
        return
    if address is None:
        # "local": a new cluster, never one that `ray start` left running on this machine
        ray.init(address="local", num_cpus=workers or os.cpu_count() or 1, _node_ip_address="127.0.0.1",
                 include_dashboard=False, log_to_driver=False, configure_logging=False)
    else:
        staging = tempfile.TemporaryDirectory(prefix="microservo-ship-")
        try:
            ray.init(address=address, runtime_env={"py_modules": _shipped(Path(staging.name)), "excludes": _EXCLUDES},
                     include_dashboard=False, log_to_driver=False, configure_logging=False)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            staging.cleanup()
            raise ConnectionError(f"--address {address}: cannot join the Ray cluster: {exc}") from None
    try:
        yield _describe(ray)
    finally:
        ray.shutdown()
        if address is not None:
            staging.cleanup()


def _shipped(staging: Path) -> list[str]:
    """The folders of :data:`PACKAGES` for ``py_modules``, each named as its package.

    Ray names a shipped folder's module by the folder's name; a package installed from a folder of another name
    (``microservo_data`` is ``data/``) is copied into ``staging`` under its own name.
    """
    folders = []
    for name in PACKAGES:
        spec = importlib.util.find_spec(name)
        if spec is None or not spec.submodule_search_locations:
            raise RuntimeError(f"the package {name} to ship to the workers is not importable as a folder here")
        folder = Path(spec.submodule_search_locations[0])
        if folder.name != name:
            folder = Path(shutil.copytree(folder, staging / name, ignore=shutil.ignore_patterns(*_EXCLUDES)))
        folders.append(str(folder))
    return folders


def _check_reachable(address: str) -> None:
    """Refuse at once an address where nothing answers (``ray.init`` would keep retrying for minutes)."""
    import socket

    if address.startswith("ray://"):
        raise ValueError(f"--address {address}: Ray Client addresses are not supported; run the command on a node of the "
                         "cluster with the head's HOST:PORT")
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"--address: expected HOST:PORT (the head's GCS address, e.g. 10.0.0.5:6379), got {address!r}")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=10).close()
    except OSError as exc:
        raise ConnectionError(f"--address {address}: no Ray head answers there ({exc})") from None


def _describe(ray) -> str:
    cpus = int(ray.cluster_resources().get("CPU", 0))
    nodes = sum(1 for n in ray.nodes() if n.get("Alive"))
    return f"Ray {ray.__version__}, {nodes} node(s), {cpus} CPUs, head {ray.get_runtime_context().gcs_address}"


def run_tasks(
    fn: Callable,
    items: Sequence[tuple],
    on_result: Callable[[int, object], None],
    *,
    workers: int | None = None,
    retries: int = 3,
    progress: bool = True,
    desc: str = "tasks",
) -> None:
    """Run ``fn(*items[k])`` for every k as Ray tasks; call ``on_result(k, value)`` on the driver as each finishes.

    ``value`` is what ``fn`` returned, or a :class:`TaskFailed` when it raised
    (or its worker died more than ``retries`` times).  Needs :func:`connect`.
    See the module docstring for retries and Ctrl-C.
    """
    import ray
    from tqdm import tqdm

    if retries < 0:
        raise ValueError(f"--retries: expected a count >= 0, got {retries}")
    if workers is not None and workers < 1:
        raise ValueError(f"--workers: expected a count >= 1, got {workers}")
    remote = ray.remote(fn).options(num_cpus=1, max_retries=retries, retry_exceptions=False)
    limit = workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
    queue = list(enumerate(items))[::-1]
    pending: dict = {}
    bar = tqdm(total=len(items), unit="task", desc=desc, disable=not progress)
    try:
        while queue or pending:
            while queue and len(pending) < limit:
                k, args = queue.pop()
                pending[remote.remote(*args)] = k
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                k = pending.pop(ref)
                on_result(k, _value(ray, ref))
                bar.update()
    finally:
        bar.close()


def _value(ray, ref) -> object:
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as exc:
        cause = exc.cause
        # the errors raised on purpose say what and where themselves (as on the command line); others get their type
        expected = isinstance(cause, (MicroservoError, ValueError, OSError))
        return TaskFailed(str(cause) if expected else f"{type(cause).__name__}: {cause}", str(exc))
    except ray.exceptions.RayError as exc:  # the worker or its node died more often than the retries allow
        return TaskFailed(f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else 'the task was lost'}", str(exc))
