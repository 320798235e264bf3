"""Where a command's independent pieces of work run: this machine's processes, or a Ray cluster.

``engine: local`` (the default) runs them as before: ``eval.workers`` and
``field.optimize.workers`` processes, ``train.workers`` runs side by side. No Ray process
is started and Ray need not be installed.

``engine: ray`` sends each piece to a Ray cluster as a task: an evaluation cell's chunk of
episodes, one tried value of the field search, one training run (a model and a seed). Ray
does the scheduling, the transfers (:func:`ray.put`: what every task shares travels once
to each node's object store) and the retries (a task whose worker dies runs again, up to
``ray.max_retries`` times). ``ray.address`` names the cluster (``HOST:PORT`` of its head,
or ``auto``); empty starts a Ray instance on this machine with ``ray.num_cpus`` CPUs.

A task computes exactly what the local engine computes for the same piece: the pieces'
numbers never depend on the process that ran them (each evaluation episode and each tried
field value follows its own seeds), and each task pins its thread counts
(:func:`pin_threads`), so a laptop and a cluster run the same computation. The CPU paths of
:mod:`herdflow.cpu_paths` travel in the workers' environment, because Ray's workers load
numpy before they import herdflow.

Typical use::

    with session(params.engine) as cluster:  # None with engine: local
        if cluster is not None:
            for result in cluster.map(run_piece, shared, pieces, labels=names):
                ...
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import socket
import tempfile
from collections import OrderedDict
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from herdflow.cpu_paths import HOST_KERNELS_VARIABLE, PINS, host_kernels_kept
from herdflow.errors import HerdflowError, ParamsError
from herdflow.loader import dataclass_from_section
from herdflow.ranges import RangeChecked, non_negative, positive

ENGINES = ("local", "ray")
# The top-level params keys that say where the work runs, never what it computes: a training
# run's id (its recipe) leaves them out, so the same run has the same id on either engine.
ENGINE_KEYS = ("engine", "ray")
# The thread-count variables a task pins (Ray sets OMP_NUM_THREADS=1 on its own on some
# machines and not on others; a task sets them all, every time). numba reads its own when it
# loads: a worker's first task sets its count, and every later task asks for its own up to it.
THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS")
# Seconds between two looks at a stop request while a task runs.
POLL_S = 0.2
# Shared setups a worker process keeps built (a stage shares one or two: its maps and model).
WORKER_CACHE_SIZE = 4


class EngineError(HerdflowError):
    """The Ray cluster cannot be reached, or a task could not be run."""


@dataclass(frozen=True)
class RayParams(RangeChecked):
    """Section ``ray``: the cluster of ``engine: ray``.

    :param address: the head node, ``HOST:PORT`` (as ``ray start --head`` prints it) or
        ``auto`` (a cluster already running on this machine); empty: start a Ray instance
        on this machine for the command, stopped when it ends
    :param num_cpus: the CPUs of that local instance (0: the machine's cores)
    :param max_retries: times a task runs again when its worker process dies
    :param connect_timeout_s: seconds to wait for the head node before giving up
    """

    address: str = ""
    num_cpus: int = non_negative(0, "0: the machine's cores")
    max_retries: int = non_negative(3)
    connect_timeout_s: float = positive(5.0)


@dataclass(frozen=True)
class EngineParams:
    """The top-level ``engine`` key and section ``ray``.

    :param engine: ``local`` (this machine's processes) or ``ray`` (a Ray cluster)
    :param ray: the cluster's settings (read only with ``engine: ray``)
    """

    engine: Literal["local", "ray"] = "local"
    ray: RayParams = field(default_factory=RayParams)

    @property
    def on_ray(self) -> bool:
        """Whether the work goes to a Ray cluster."""
        return self.engine == "ray"


def engine_params_from(raw: Mapping, source: str = "params.yaml") -> EngineParams:
    """``engine`` and ``ray`` of a parsed params file.

    :raises ParamsError: for an engine outside :data:`ENGINES` or a bad ``ray`` value
    """
    engine = raw.get("engine", "local")
    if engine is None:
        engine = "local"
    if engine not in ENGINES:
        raise ParamsError(source, "engine", f"expected one of {', '.join(ENGINES)}, got {engine!r}")
    section = raw.get("ray") or {}
    if not isinstance(section, Mapping):
        raise ParamsError(source, "ray", "expected a mapping")
    return EngineParams(engine, dataclass_from_section(RayParams, section, source, "ray"))


def pin_threads(threads: int) -> None:
    """Run this process's torch and numba on ``threads`` threads, and set the thread-count
    variables for any library that loads after (what every Ray task does first)."""
    import sys

    for name in THREAD_VARIABLES:
        # numba refuses another NUMBA_NUM_THREADS once its threads run: set it before it loads only.
        if name != "NUMBA_NUM_THREADS" or "numba" not in sys.modules:
            os.environ[name] = str(int(threads))
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(int(threads))
    if "numba" in sys.modules:
        numba = sys.modules["numba"]
        numba.set_num_threads(max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS)))


def worker_environment() -> dict[str, str]:
    """The variables every Ray worker starts with: herdflow's CPU paths (unless the host's
    kernels were asked for), one thread per library until a task pins its own, and numba's
    compile cache (so a worker compiles a kernel once, from the cache the others share)."""
    env = {name: "1" for name in THREAD_VARIABLES}
    if host_kernels_kept():
        env[HOST_KERNELS_VARIABLE] = os.environ[HOST_KERNELS_VARIABLE]
    else:
        env.update(PINS)
    cache = os.environ.get("NUMBA_CACHE_DIR") or str(Path(tempfile.gettempdir()) / "herdflow-numba-cache")
    env["NUMBA_CACHE_DIR"] = cache
    return env


def init_options() -> dict[str, Any]:
    """The keywords of :func:`ray.init` every herdflow session uses: the workers' environment
    (:func:`worker_environment`), and no worker output or Ray log lines on the terminal (a task's
    error comes back with its result)."""
    return {"runtime_env": {"env_vars": worker_environment()}, "log_to_driver": False, "logging_level": "WARNING"}


def _head_reachable(address: str, timeout: float) -> None:
    """Refuse, within ``timeout`` seconds, a ``HOST:PORT`` that no process answers on (Ray
    itself keeps retrying for about twenty seconds)."""
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise EngineError(f"ray.address: expected HOST:PORT (as `ray start --head` prints it) or auto, got {address!r}")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout):
            pass
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise EngineError(f"ray.address: no Ray head node answers at {address} ({reason})") from None


# Built setups of this worker process, by the key of the shared object they were built from.
_WORKER_CACHE: OrderedDict[str, Any] = OrderedDict()


def worker_cached(key: str, build: Callable[[], Any]) -> Any:
    """What ``build()`` returns, built once per worker process and key (the last few kept)."""
    if key not in _WORKER_CACHE:
        _WORKER_CACHE[key] = build()
        while len(_WORKER_CACHE) > WORKER_CACHE_SIZE:
            _WORKER_CACHE.popitem(last=False)
    _WORKER_CACHE.move_to_end(key)
    return _WORKER_CACHE[key]


def _task(function: Callable, key: str, shared_ref: list, item: Any, threads: int) -> Any:
    """One Ray task: pin the threads, fetch the shared object once per worker, run."""
    import ray

    pin_threads(threads)
    # The reference is wrapped in a list so that Ray passes it unresolved: a worker that
    # already holds the shared object does not fetch and unpickle it again.
    shared = worker_cached(f"shared:{key}", lambda: ray.get(shared_ref[0]))
    return function(shared, key, item)


def local_file(data: bytes, suffix: str) -> Path:
    """A file holding ``data`` on this node (written once per content, by its digest): how a
    model file that travelled through the object store is opened by a worker."""
    digest = hashlib.sha256(data).hexdigest()[:24]
    path = Path(tempfile.gettempdir()) / "herdflow-ray-files" / f"{digest}{suffix}"
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_name(f"{path.name}.{os.getpid()}.part")
        partial.write_bytes(data)
        os.replace(partial, path)
    return path


class RayCluster:
    """A connection to a Ray cluster for one command (:func:`connect`).

    :param params: section ``ray``
    """

    def __init__(self, params: RayParams) -> None:
        self.params = params
        self._started = False
        self._remote: dict[bool, Any] = {}

    def __enter__(self) -> RayCluster:
        try:
            import ray
        except ImportError:
            raise EngineError("engine: ray needs the ray package: pip install -e '.[ray]'") from None
        if ray.is_initialized():  # a session the caller opened (a notebook, the tests)
            return self
        address = self.params.address.strip()
        if address and address != "auto":
            _head_reachable(address.removeprefix("ray://"), self.params.connect_timeout_s)
        try:
            if address:
                ray.init(address=address, **init_options())
            else:
                cpus = self.params.num_cpus or os.cpu_count() or 1
                ray.init(num_cpus=cpus, include_dashboard=False, **init_options())
        except ConnectionError as exc:
            raise EngineError(f"ray.address: {' '.join(str(exc).split())}") from None
        self._started = True
        return self

    def __exit__(self, *exc_info: Any) -> None:
        if self._started:
            import ray

            ray.shutdown()

    @property
    def cpus(self) -> int:
        """The CPUs of the cluster's nodes together."""
        import ray

        return max(1, int(ray.cluster_resources().get("CPU", 1)))

    def map(
        self,
        function: Callable[[Any, str, Any], Any],
        shared: Any,
        items: Sequence[Any],
        *,
        labels: Sequence[str],
        threads: int = 1,
        cpus: int = 1,
        stop: Callable[[], bool] | None = None,
        fresh_process: bool = False,
    ) -> Iterator[Any]:
        """``function(shared, key, item)`` for every item, each a Ray task; the results in
        ``items`` order (each as soon as it and those before it are done).

        :param function: a module-level function (tasks find it by name)
        :param shared: what every task reads, put in the object store once
        :param items: one task each
        :param labels: each item's name, for the message of a task that fails
        :param threads: the torch and numba threads of each task (:func:`pin_threads`)
        :param cpus: the CPUs Ray reserves for each task
        :param stop: asked while waiting: once it says True, every task gets a SIGINT (as
            Ray's cancel sends it; a task that handles it ends its own way), and the results
            end once they all have
        :param fresh_process: each task in a worker process of its own, ended after it (a
            training run: nothing of an earlier task's torch or numba state carries over)
        :raises EngineError: ``LABEL: message`` for the first task that raised a herdflow
            error or whose worker died more than ``ray.max_retries`` times (the others are
            cancelled)
        """
        import ray
        from ray.exceptions import RayError, RayTaskError, TaskCancelledError

        if fresh_process not in self._remote:  # max_calls is no option of .options(): one function each
            self._remote[fresh_process] = ray.remote(max_calls=1 if fresh_process else 0)(_task)
        shared_ref = ray.put(shared)
        key = shared_ref.hex()
        task = self._remote[fresh_process].options(
            num_cpus=cpus, max_retries=self.params.max_retries, retry_exceptions=False
        )
        refs = [task.remote(function, key, [shared_ref], item, threads) for item in items]
        try:
            for label, ref in zip(labels, refs):
                while stop is not None and not ray.wait([ref], timeout=POLL_S)[0]:
                    if stop():
                        for other in refs:  # a SIGINT in each running task (a queued one never starts)
                            ray.cancel(other)
                        ray.wait(refs, num_returns=len(refs))  # each stopped task ends as it would alone
                        return
                try:
                    yield ray.get(ref)
                except RayTaskError as exc:
                    cause = exc.cause if isinstance(exc.cause, BaseException) else None
                    if isinstance(cause, HerdflowError):
                        raise EngineError(f"{label}: {cause}") from None
                    if cause is not None:
                        raise cause from None
                    raise
                except RayError as exc:  # its worker died once more than it may be retried
                    if isinstance(exc, TaskCancelledError):
                        raise
                    first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
                    raise EngineError(
                        f"{label}: its worker died {self.params.max_retries + 1} times ({first})"
                    ) from None
        finally:
            for ref in refs:  # an error, or a caller that stopped reading: nothing runs on
                if not ray.wait([ref], timeout=0)[0]:
                    ray.cancel(ref, force=True)


def session(params: EngineParams) -> contextlib.AbstractContextManager[RayCluster | None]:
    """The command's cluster with ``engine: ray`` (:func:`connect`), None with ``engine: local``."""
    return connect(params.ray) if params.on_ray else contextlib.nullcontext(None)


def connect(params: RayParams) -> RayCluster:
    """A context manager holding a connection to the cluster ``params`` names (starting a
    local instance when ``params.address`` is empty; a session already open is used as is).

    :raises EngineError: within ``params.connect_timeout_s`` when no head node answers
    """
    return RayCluster(params)
