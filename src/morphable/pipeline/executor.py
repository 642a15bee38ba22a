"""Map a function over items, in this process or as tasks on a Dask cluster.

The per-scan stages of a build (read, landmarks, registration) are independent; the
global steps between them (GPA, the reference, PCA) are not. :func:`map_items` runs one
per-scan stage: each item's result comes back **in input order**, with the failures a
stage expects (:class:`~morphable.errors.MorphableError`, ``ValueError``) caught in the
task and returned as messages, so a bad scan never stops the others.

Results do not depend on where a task ran: a task is a pure function of its item and
the shared arguments, and the caller combines results in input order, so 1 or N workers
give the same bytes (``tests/correspond/test_parallel.py``).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from morphable.errors import MorphableError

__all__ = ["Outcome", "iter_items", "map_items"]

#: Exceptions a per-scan task turns into a recorded failure; anything else is a bug and
#: propagates (STYLE: no ``except Exception`` around whole stages).
EXPECTED_FAILURES = (MorphableError, ValueError)


#: Environment variables that set BLAS / OpenMP thread counts (Dask sets them to 1 in
#: its worker processes unless told otherwise).
_THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


@dataclass(frozen=True)
class Outcome:
    """One item's result: ``value`` or, when the task failed as expected, ``error``."""

    value: Any = None
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


def _run(function: Callable, item, shared: Mapping[str, Any]) -> Outcome:
    try:
        return Outcome(function(item, **shared))
    except EXPECTED_FAILURES as error:
        return Outcome(error=str(error))


def _run_shared(item, function: Callable, **shared) -> Outcome:
    """Dask task body: ``shared`` arrives resolved from scattered data."""
    return _run(function, item, shared)


def map_items(
    function: Callable,
    items: Sequence,
    *,
    shared: Mapping[str, Any] | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> list[Outcome]:
    """``[function(item, **shared) for item in items]`` with expected failures caught.

    Parameters
    ----------
    function : callable
        ``function(item, **shared)``; a module-level function (Dask pickles it).
    items : sequence
        Picklable items.
    shared : mapping of str to object, optional
        Keyword arguments common to every call (sent to each Dask worker once).
    workers : int, optional
        None or 1: run in this process, in order (no Dask). N > 1: a local Dask cluster
        of N single-threaded worker processes, started and closed by this call.
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``): run there instead;
        ``workers`` is then ignored. Its workers must import the same ``morphable``, see
        the items' files at the same paths (a shared file system) and, for results
        bit-identical to an in-process run, use the same BLAS thread count
        (``OMP_NUM_THREADS``) as this process.
    progress : callable, optional
        ``progress(done, total)`` after each item, in completion order.

    Returns
    -------
    list of Outcome
        In the order of ``items``.

    Examples
    --------
    >>> [o.value for o in map_items(lambda x, k: x * k, [1, 2, 3], shared={"k": 10})]
    [10, 20, 30]
    >>> map_items(int, ["7", "x"])[1].error
    "invalid literal for int() with base 10: 'x'"
    """
    outcomes: list[Outcome | None] = [None] * len(items)
    for index, outcome in iter_items(
        function, items, shared=shared, workers=workers, scheduler=scheduler, progress=progress
    ):
        outcomes[index] = outcome
    return outcomes  # type: ignore[return-value]


def iter_items(
    function: Callable,
    items: Sequence,
    *,
    shared: Mapping[str, Any] | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> Iterator[tuple[int, Outcome]]:
    """:func:`map_items` as a stream: ``(index, outcome)`` pairs as the items finish.

    In this process the order is the items' order; on Dask it is completion order, and
    each result is released from the cluster as soon as it has been handed over, so a
    caller that stores results away (e.g. on disk) as they come holds a bounded number
    of them in memory. Arguments as :func:`map_items`.

    Examples
    --------
    >>> sorted((i, o.value) for i, o in iter_items(abs, [-1, 2]))
    [(0, 1), (1, 2)]
    """
    shared = dict(shared or {})
    if workers is not None and workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    total = len(items)
    if total == 0:  # nothing to run: no cluster to start (and Dask cannot scatter [])
        return iter(())
    if scheduler is None and (workers is None or workers == 1):
        return _iter_local(function, items, shared, progress, total)
    return _iter_dask(function, items, shared, workers, scheduler, progress)


def _iter_local(function, items, shared, progress, total) -> Iterator[tuple[int, Outcome]]:
    for done, item in enumerate(items, start=1):
        outcome = _run(function, item, shared)
        if progress is not None:
            progress(done, total)
        yield done - 1, outcome


def _iter_dask(function, items, shared, workers, scheduler, progress):
    import dask
    from distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler is None:
        # Dask pins each worker's BLAS to one thread; a different thread count changes
        # the rounding of BLAS results (1e-13 mm in NICP), so the workers keep this
        # process's thread settings instead: the same bytes as in-process.
        environ = dict(dask.config.get("distributed.nanny.pre-spawn-environ", {}))
        for name in _THREAD_VARIABLES:
            environ.pop(name, None)
        with dask.config.set({"distributed.nanny.pre-spawn-environ": environ}):
            cluster = LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=":0",  # any free port: no clash with other clusters
                # a worker's heartbeat racing the shutdown logs a traceback at ERROR that
                # means nothing; task failures reach the caller through the futures
                silence_logs=logging.CRITICAL,
            )
    client = Client(cluster if cluster is not None else scheduler)
    try:
        scattered = {k: client.scatter(v, broadcast=True) for k, v in shared.items()}
        # items go as data, not inside the task graph (they hold per-scan arrays)
        inputs = client.scatter(list(items), hash=False)
        futures = client.map(_run_shared, inputs, function=function, pure=False, **scattered)
        index = {future.key: i for i, future in enumerate(futures)}
        total = len(futures)
        pending = as_completed(futures)
        del futures, inputs  # only `pending` holds them: each is released once handed over
        for done, future in enumerate(pending, start=1):
            outcome = future.result()
            i = index.pop(future.key)
            del future
            if progress is not None:
                progress(done, total)
            yield i, outcome
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
