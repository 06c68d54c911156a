"""Where the work units of an evaluation, a campaign or a sweep run: one dispatcher, two backends.

Every long run of ``evaluate.py`` is a list of independent work units (an episode of the
report, a case of the campaign) and one function of a unit, so all of them go through
:func:`dispatch`:

- ``"local"`` (the default): in this process (``workers=1``) or in ``workers`` processes of a
  ``multiprocessing`` pool (``spawn``, one BLAS/OpenMP thread each unless the environment says
  otherwise);
- ``"ray"``: as Ray tasks (``ray.remote``), on a new local Ray started here
  (``ray.init(address="local")``, every CPU of this machine) or on a running cluster
  (``ray.init(address=...)``; ``"auto"`` for one started on this machine with ``ray start``);
  needs ``pip install -e ".[ray]"``. A Ray already initialised in this process is used as it is.

Units carry only names and numbers and every process builds its own envs and operators, so the
backend changes when and where a unit runs, never what it computes: the callers sort the
results by unit, and the metrics are the same on every backend (timing apart).

:class:`Progress` is the bar every long run shows on stderr: a tqdm bar on a terminal, one
plain line per tenth of the work otherwise (logs, CI), nothing when disabled (``--quiet``).
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any, TextIO, TypeVar

from tqdm import tqdm

__all__ = ["BACKENDS", "RAY_INSTALL_HINT", "Progress", "check_backend", "default_workers", "dispatch", "ray_module"]

#: the backends of :func:`dispatch`
BACKENDS: tuple[str, ...] = ("local", "ray")
#: what to run when Ray is asked for but not installed
RAY_INSTALL_HINT = 'pip install -e ".[ray]"  (or: pip install "ray>=2.9,<3")'

U = TypeVar("U")
R = TypeVar("R")


def default_workers() -> int:
    """The local processes a run uses unless told otherwise: ``$SAFESHARE_WORKERS`` if set (a
    shared machine, a CI runner, the test suite: spawned workers each import the package again),
    else the CPUs this process may run on (``os.sched_getaffinity`` where the platform has it,
    else ``os.cpu_count()``), at least 1.

    Raises:
        ValueError: ``$SAFESHARE_WORKERS`` is not a whole number >= 1.
    """
    text = os.environ.get("SAFESHARE_WORKERS", "").strip()
    if text:
        if not text.isdigit() or int(text) < 1:
            raise ValueError(f"SAFESHARE_WORKERS must be a whole number >= 1 (the default worker count), got {text!r}")
        return int(text)
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # macOS, Windows
        n = os.cpu_count() or 1
    return max(int(n), 1)


def ray_module() -> Any:
    """``import ray``, or a clear error.

    Raises:
        ImportError: Ray is not installed; the message gives the pip command.
    """
    try:
        import ray
    except ImportError as exc:
        raise ImportError(f"--backend ray needs Ray, which is not installed here: {RAY_INSTALL_HINT}") from exc
    return ray


def check_backend(backend: str, workers: int, address: str | None) -> None:
    """Check a (backend, workers, address) triple before anything runs.

    Raises:
        TypeError: ``backend`` or ``address`` is not a str, ``workers`` not an int.
        ValueError: an unknown backend, ``workers < 1``, an address with the local backend, or
            ``workers > 1`` with Ray (Ray schedules on every CPU it has; see :func:`dispatch`).
        ImportError: ``backend="ray"`` without Ray installed (the message gives the pip command).
    """
    if not isinstance(backend, str):
        raise TypeError(f"backend must be a str, one of {list(BACKENDS)}; got {type(backend).__name__}")
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; expected one of {list(BACKENDS)}")
    if isinstance(workers, bool) or not isinstance(workers, int):
        raise TypeError(f"workers must be an int >= 1, got {type(workers).__name__}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if address is not None and not isinstance(address, str):
        raise TypeError(f"address must be a str such as 'auto' or 'HOST:6379', got {type(address).__name__}")
    if backend == "local" and address is not None:
        raise ValueError(f"an address ({address!r}) needs backend 'ray'; the local backend runs on this machine")
    if backend == "ray":
        if workers != 1:
            raise ValueError(
                f"workers ({workers}) is for the local backend; Ray runs on every CPU of the local Ray or of the "
                "cluster (to use fewer, start one with `ray start --head --num-cpus K` and give its address)"
            )
        ray_module()


# -- the local backend --------------------------------------------------------------------------
#: thread pools of numpy's BLAS and OpenMP, one thread each in a worker (the workers are the parallelism)
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def _one_thread_per_worker() -> Iterator[None]:
    """Set the thread variables (unless the user set them) while the pool's processes start.

    A ``spawn`` worker imports numpy while it unpickles its initializer, before running it, so
    the variables must already be in the environment it inherits from this process.
    """
    added = [k for k in THREAD_VARS if k not in os.environ]
    for k in added:
        os.environ[k] = "1"
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


def init_worker() -> None:
    """Every evaluation worker's initializer (the runner's and the campaign's): one thread for
    OpenMP and torch in this process. A ``spawn`` worker has the thread variables from its parent
    (:func:`_one_thread_per_worker`); a Ray worker does not, so they are set here for what starts
    after (OpenMP, torch: its thread pool reads ``OMP_NUM_THREADS`` when it is imported); a torch
    already imported is set to one thread."""
    for k in THREAD_VARS:
        os.environ.setdefault(k, "1")
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(1)


def _local(fn: Callable[[U], R], units: Sequence[U], workers: int, initializer: Callable[[], None] | None,
           chunksize: int) -> Iterator[R]:
    workers = min(workers, max(len(units), 1))  # no idle processes to start for a short list
    if workers == 1:
        for u in units:
            yield fn(u)
        return
    # the first unit here, before the pool: it compiles (or loads) the kernels the units share
    # into numba's disk cache, which the workers then load; started at once, every worker would
    # compile them itself (on a fresh machine, the compile's CPU time once per worker)
    yield fn(units[0])
    rest = list(units[1:])
    ctx = mp.get_context("spawn")
    with _one_thread_per_worker(), ctx.Pool(min(workers, len(rest)), initializer=initializer) as pool:
        yield from pool.imap_unordered(fn, rest, chunksize=chunksize)


# -- the Ray backend ----------------------------------------------------------------------------
_INITIALISED: set[str] = set()  # per worker process: the initializers already run
_REMOTE: dict[str, Any] = {}  # per driver: the remote function, made once


def _call_in_ray(fn: Callable[[U], R], initializer: Callable[[], None] | None, unit: U) -> R:
    """The body of every Ray task: run the worker's initializer once per process, then ``fn``."""
    if initializer is not None:
        key = f"{initializer.__module__}.{initializer.__qualname__}"
        if key not in _INITIALISED:
            initializer()
            _INITIALISED.add(key)
    return fn(unit)


def _ray_init(address: str | None) -> Any:
    ray = ray_module()
    if not ray.is_initialized():
        # address None: a new local Ray with every CPU of this machine ("local": not whatever
        # /tmp/ray/ray_current_cluster or RAY_ADDRESS points to, which may be stale and hang);
        # else the cluster at address, with its own resources
        ray.init(address=address or "local", include_dashboard=False, logging_level="WARNING")
    if "call" not in _REMOTE:
        _REMOTE["call"] = ray.remote(num_cpus=1, max_retries=0)(_call_in_ray)
    return ray


def _ray(fn: Callable[[U], R], units: Sequence[U], address: str | None, initializer: Callable[[], None] | None,
         max_in_flight: int | None) -> Iterator[R]:
    ray = _ray_init(address)
    remote = _REMOTE["call"]
    limit = max_in_flight or max(2 * int(ray.cluster_resources().get("CPU", 1)), 2)
    todo = iter(units)
    pending: list[Any] = []
    try:
        for u in todo:
            pending.append(remote.remote(fn, initializer, u))
            if len(pending) >= limit:
                break
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for u in todo:  # keep the queue full, in unit order
                pending.append(remote.remote(fn, initializer, u))
                break
            yield ray.get(done[0])
    finally:
        for ref in pending:  # an error or an interrupted run: do not leave tasks behind
            ray.cancel(ref, force=True)


def dispatch(
    fn: Callable[[U], R],
    units: Iterable[U],
    *,
    backend: str = "local",
    workers: int = 1,
    address: str | None = None,
    initializer: Callable[[], None] | None = None,
    chunksize: int = 1,
    max_in_flight: int | None = None,
) -> Iterator[R]:
    """Run ``fn`` on every unit; yield the results as they finish (not in unit order).

    Args:
        fn: a module-level function of one unit (picklable by reference), e.g. ``run_job``.
        units: picklable work units; tag them (an index) to put the results back in order.
        backend: ``"local"`` (this process or a ``spawn`` pool) or ``"ray"`` (Ray tasks).
        workers: local processes (1: in this process); must be 1 with Ray.
        address: Ray only: a running cluster's address (``"auto"``, ``"HOST:6379"``,
            ``"ray://HOST:10001"``); None starts a new local Ray with every CPU of this machine.
            An already initialised Ray is used as it is.
        initializer: run once in every worker process before its first unit (threads, env vars).
        chunksize: units per message of the local pool.
        max_in_flight: Ray only: tasks submitted at once (default twice the cluster's CPUs), so
            that a long list does not flood the scheduler and an interrupted run stops early.

    Raises:
        TypeError, ValueError, ImportError: see :func:`check_backend`.
    """
    check_backend(backend, workers, address)
    units = list(units)
    if backend == "ray":
        return _ray(fn, units, address, initializer, max_in_flight)
    return _local(fn, units, workers, initializer, chunksize)


# -- progress ------------------------------------------------------------------------------------
class Progress:
    """A progress display on stderr: tqdm on a terminal, plain lines elsewhere, or nothing.

    Args:
        total: units of work (episodes).
        desc: what runs (``"evaluate"``, ``"campaign"``).
        enabled: False shows nothing (``--quiet``).
        unit: the unit's name (plural: ``"episodes"``).
        counts_unit: what the counts given to :meth:`update` count (``"episodes violating"``).
        file: where to write (default ``sys.stderr``).
        tty: force the terminal (True) or plain-line (False) form; default: ``file.isatty()``.

    On a terminal, the bar's postfix shows the counts given to :meth:`update`; elsewhere one line
    ``desc: done/total unit (pct%); counts_unit: name value, ...; elapsed`` is written after the
    first update (the first case or episode: a long run shows it is running), at every tenth of
    the work and at the end, so logs stay short.
    """

    def __init__(self, total: int, desc: str, enabled: bool = True, unit: str = "episodes",
                 file: TextIO | None = None, tty: bool | None = None, counts_unit: str = "") -> None:
        if isinstance(total, bool) or not isinstance(total, int) or total < 0:
            raise ValueError(f"total must be an int >= 0, got {total!r}")
        self.total, self.desc, self.unit, self.enabled = total, desc, unit, bool(enabled)
        self.counts_unit = counts_unit
        self.file = file if file is not None else sys.stderr
        self.tty = bool(getattr(self.file, "isatty", lambda: False)()) if tty is None else bool(tty)
        self.n = 0
        self.counts: dict[str, int] = {}
        self._next_line = 1
        self._line_n = -1  # the n of the last plain line written
        self._bar: tqdm | None = None
        self._t0 = time.perf_counter()
        if self.enabled and self.tty:
            self._bar = tqdm(total=total, desc=desc, unit=unit, file=self.file, dynamic_ncols=True)

    def update(self, n: int = 1, **counts: int) -> None:
        """``n`` more units done; ``counts`` are added to the running counts (e.g. ``violating=1``)."""
        self.n += n
        for k, v in counts.items():
            self.counts[k] = self.counts.get(k, 0) + int(v)
        if not self.enabled:
            return
        if self._bar is not None:
            if counts:
                suffix = f" {self.counts_unit}" if self.counts_unit else ""
                self._bar.set_postfix({f"{k}{suffix}": v for k, v in self.counts.items()}, refresh=False)
            self._bar.update(n)
            return
        first = self.n == n  # the first update: one line at once, not after a tenth of the work
        if self.total and (first or self.n * 10 >= self._next_line * self.total):
            self._next_line = max(self.n * 10 // self.total + 1, self._next_line)
            self._line()

    def _line(self) -> None:
        pct = 100.0 * self.n / self.total if self.total else 100.0
        self._line_n = self.n
        extra = ", ".join(f"{k} {v}" for k, v in self.counts.items())
        if extra:
            extra = f"; {self.counts_unit}: {extra}" if self.counts_unit else f"; {extra}"
        self.file.write(f"{self.desc}: {self.n}/{self.total} {self.unit} ({pct:.0f}%){extra}; "
                        f"{time.perf_counter() - self._t0:.1f} s\n")
        self.file.flush()

    def close(self) -> None:
        """End the display (a last line if the plain form has not written the 100% one)."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        elif self.enabled and not self.tty and self.n < self.total and self._line_n != self.n:
            self._line()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
