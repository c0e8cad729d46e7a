"""A sweep's points as tasks, run in this process one after another or on Ray (``--ray``): each
result handed back the moment it finishes, a failed point reported with its error while the others
go on, a progress bar over the points with the running best.

A point is a ``Task``: one call of a top-level function with its arguments, the CPUs it asks for
and its key, ``(config hash, seed)``, under which its results are stored and a resumed sweep finds
them. ``--ray`` alone starts a local Ray on this machine's cores; ``--ray auto`` joins the cluster
``ray start --head`` started (or ``RAY_ADDRESS``); ``--ray HOST:PORT`` joins that one. Every node
runs the same checkout, installed with ``pip install -e '.[cluster]'``: a task's function is
imported by name there, its arguments (configs, not paths to them) travel with it, and what it
returns comes back to the process that writes the results. A task computes on the BLAS and torch
threads of the process that started the sweep (``call``), so its figures are the same sweep's
without ``--ray``, to the last digit. Ray is the optional ``cluster`` extra; nothing here imports
it unless ``--ray`` is given.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import logging
import multiprocessing
import os
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import ExitStack, contextmanager
from typing import Any

from configs.errors import HamrlError

log = logging.getLogger(__name__)

LOCAL = "local"  # ``--ray`` without an address: a Ray started here, on this machine's cores
# "0": Ray's one-machine mode (its default on macOS), every address a loopback one; set for a
# local Ray before Ray is imported, which reads it once
LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
HASH_CHARS = 16  # hex digits of a config hash (64 bits: no two points of a sweep collide)
ERROR_CHARS = 400  # a failure's message as reported (the full traceback goes to the log)


class ClusterError(HamrlError):
    """Ray is wanted but missing, or could not be started or joined."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class Task:
    """One point of a sweep: one call ``fn(*args)``."""

    config_hash: str
    """What the point computes, but its seed (``config_hash``): equal hashes, equal results."""
    seed: int
    """The point's seed (-1 where it has none, as the reference policies)."""
    label: str
    """How the progress bar and a failure name it (``hamrl@g8 seed 0``)."""
    fn: Callable[..., Any]
    """A module-level function (a Ray worker imports it by name)."""
    args: tuple[Any, ...]
    """Its arguments: picklable values, sent to the Ray worker that runs it."""
    num_cpus: float = 1.0
    """The CPUs the point asks Ray for (its ``train.threads``); ignored in this process."""

    def __post_init__(self) -> None:
        if self.num_cpus <= 0:
            raise ValueError(f"Task {self.label}: num_cpus={self.num_cpus}, allowed > 0")

    @property
    def key(self) -> tuple[str, int]:
        """Where its results are stored: ``(config_hash, seed)``."""
        return (self.config_hash, self.seed)


@dataclasses.dataclass(frozen=True)
class Failure:
    """A point that raised or whose worker died: its task and the error, one line."""

    task: Task
    error: str

    def row(self) -> dict[str, Any]:
        """The failure as a JSON-ready record (the summary's ``failed`` list)."""
        return {"label": self.task.label, "config_hash": self.task.config_hash,
                "seed": self.task.seed, "error": self.error}  # fmt: skip


def config_hash(*parts: Any) -> str:
    """A stable hash of configs and values (dataclasses by their fields, in sorted key order)."""

    def plain(value: Any) -> Any:
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, dict):
            return {str(k): plain(v) for k, v in value.items()}
        if isinstance(value, list | tuple):
            return [plain(v) for v in value]
        return value if isinstance(value, int | float | str | bool | None) else str(value)

    text = json.dumps([plain(p) for p in parts], sort_keys=True, allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()[:HASH_CHARS]


def add_ray_argument(parser: argparse.ArgumentParser) -> None:
    """``--ray [ADDRESS]`` (``args.ray``: None without it, ``LOCAL`` with no address)."""
    parser.add_argument(
        "--ray",
        nargs="?",
        const=LOCAL,
        default=None,
        metavar="ADDRESS",
        help="run every point as one Ray task (pip install -e '.[cluster]'): alone, a local Ray"
        " on this machine's cores; 'auto' joins the running cluster (ray start --head), or give"
        " HOST:PORT",
    )


@contextmanager
def torch_threads(threads: int) -> Iterator[None]:
    """``threads`` torch intra-op threads (``train.threads``; 0 leaves torch's) while inside,
    restored after: a point computes the same floats in this process and in a Ray worker."""
    import torch

    before = torch.get_num_threads()
    if threads > 0:
        torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


class _Progress:
    """The bar over points; its postfix the running best of ``score`` and the failures."""

    def __init__(self, total: int, desc: str, score: Callable[[Any], tuple[str, float] | None]):
        from tqdm import tqdm

        self.bar = tqdm(total=total, desc=desc, unit="point")
        self.score, self.failed = score, 0
        self.best: tuple[str, float] | None = None

    def done(self, task: Task, result: Any) -> None:
        got = self.score(result)
        if got is not None and (self.best is None or got[1] > self.best[1]):
            self.best = got
        self.update()

    def fail(self, failure: Failure) -> None:
        self.failed += 1
        self.bar.write(f"point {failure.task.label} failed: {failure.error}")
        self.update()

    def update(self) -> None:
        postfix = {} if self.best is None else {"best": f"{self.best[0]} {self.best[1]:.4g}"}
        self.bar.set_postfix(postfix | ({"failed": self.failed} if self.failed else {}))
        self.bar.update(1)

    def close(self) -> None:
        self.bar.close()


def _one_line(error: BaseException) -> str:
    cause = getattr(error, "cause", None)  # a RayTaskError carries the point's own exception
    err = cause if isinstance(cause, BaseException) else error
    lines = [line for line in str(err).strip().splitlines() if line.strip()]
    text = f"{type(err).__name__}: {lines[-1] if lines else ''}".strip()
    return text if len(text) <= ERROR_CHARS else text[: ERROR_CHARS - 3] + "..."


def process_threads() -> dict[str, int]:
    """The threads this process computes with: its BLAS's (where threadpoolctl, of the cluster
    extra, is installed) and torch's (where torch is loaded)."""
    import numpy  # noqa: F401 - loads the BLAS that threadpoolctl reports

    threads: dict[str, int] = {}
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        pass
    else:
        blas = [int(i["num_threads"]) for i in threadpool_info() if i["user_api"] == "blas"]
        threads |= {"blas": max(blas)} if blas else {}
    torch = sys.modules.get("torch")
    if torch is not None:
        threads["torch"] = int(torch.get_num_threads())
    return threads


def call(threads: Mapping[str, int], fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)`` on ``threads`` (``process_threads`` of the process that started the sweep):
    the one function a Ray worker or a pool process runs. A BLAS sums in another order on another
    thread count (``horizon_dp`` at 40 UAVs moves in the fourth digit between 1 and 2 threads)
    and Ray starts its workers on one thread per CPU asked for, so without this a point's floats
    would depend on where it ran."""
    with ExitStack() as stack:
        if "blas" in threads:
            from threadpoolctl import threadpool_limits

            stack.enter_context(threadpool_limits(limits=threads["blas"], user_api="blas"))
        if "torch" in threads:
            stack.enter_context(torch_threads(threads["torch"]))
        return fn(*args)


def run(
    tasks: Sequence[Task],
    on_done: Callable[[Task, Any], None],
    address: str | None = None,
    desc: str = "points",
    score: Callable[[Any], tuple[str, float] | None] = lambda result: None,
    jobs: int = 1,
) -> list[Failure]:
    """Every task's ``fn(*args)``; ``on_done(task, result)`` as each one finishes (in this
    process, in finishing order); the failures, in the order they happened.

    ``address`` None runs the tasks here in their order (``jobs`` > 1: that many at a time in
    spawned processes); otherwise each is one Ray task with its ``num_cpus`` and no retry (a
    point whose worker is killed is reported, not run again), on the Ray this process already
    joined or on ``address`` (``LOCAL``: a new local one). ``score`` gives a result's (name,
    figure) for the bar's running best, or None.
    """
    progress = _Progress(len(tasks), desc, score)
    failures: list[Failure] = []

    def finished(task: Task, result: Any) -> None:
        on_done(task, result)
        progress.done(task, result)

    def failed(task: Task, error: BaseException) -> None:
        log.debug("point %s failed", task.label, exc_info=error)
        failures.append(Failure(task, _one_line(error)))
        progress.fail(failures[-1])

    try:
        if address is None and jobs > 1 and len(tasks) > 1:
            _run_in_pool(tasks, jobs, finished, failed)
        elif address is None:
            for task in tasks:
                try:
                    result = task.fn(*task.args)
                except Exception as e:  # a failed point is reported; the others go on
                    failed(task, e)
                    continue
                finished(task, result)
        elif tasks:
            _run_on_ray(tasks, address, finished, failed)
    finally:
        progress.close()
    return failures


def _run_in_pool(
    tasks: Sequence[Task],
    jobs: int,
    finished: Callable[[Task, Any], None],
    failed: Callable[[Task, BaseException], None],
) -> None:
    ctx = multiprocessing.get_context("spawn")  # no torch state forked into the workers
    threads = process_threads()
    with ProcessPoolExecutor(jobs, mp_context=ctx) as pool:
        futures = {pool.submit(call, threads, t.fn, *t.args): t for t in tasks}
        for future in as_completed(futures):
            try:
                result = future.result()
            except Exception as e:  # raised in the point, or its process died (BrokenProcessPool)
                failed(futures[future], e)
                continue
            finished(futures[future], result)


PROBE_S = 5.0  # how long ``--ray HOST:PORT`` waits for a TCP answer before it says none came


def _probe(address: str) -> None:
    """A one-line error for ``--ray HOST:PORT`` where nothing answers (Ray itself would wait on
    its own timeout, minutes); ``LOCAL``, ``auto`` and ``ray://`` addresses are Ray's to check."""
    import socket

    host, _, port = address.rpartition(":")
    if address in (LOCAL, "auto") or "://" in address or not host or not port.isdigit():
        return
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=PROBE_S).close()
    except OSError as e:
        raise ClusterError(
            f"--ray {address}: no Ray head answers there ({e.strerror or e}); start one with"
            f" `ray start --head --port {port}` on that machine, or give --ray auto"
        ) from None


def _run_on_ray(
    tasks: Sequence[Task],
    address: str,
    finished: Callable[[Task, Any], None],
    failed: Callable[[Task, BaseException], None],
) -> None:
    if address == LOCAL and "ray" not in sys.modules:
        os.environ.setdefault(LOOPBACK_ENV, "0")  # a Ray of this machine alone: loopback only
    try:
        import ray
    except ImportError:
        raise ClusterError(
            "--ray needs Ray, the cluster extra: pip install -e '.[cluster]'"
        ) from None
    started = not ray.is_initialized()
    if started:
        _probe(address)
        start = time.monotonic_ns()
        try:
            if address == LOCAL:
                ray.init(include_dashboard=False)
            else:
                ray.init(address=address)
        except (ConnectionError, RuntimeError, ValueError) as e:
            raise ClusterError(f"--ray {address}: could not start or join Ray ({e})") from None
        log.info("ray up in %.1f s: %s CPUs", (time.monotonic_ns() - start) / 1e9,
                 ray.cluster_resources().get("CPU"))  # fmt: skip
    try:
        remote = ray.remote(max_retries=0)(call)
        threads = process_threads()
        pending = {
            remote.options(num_cpus=t.num_cpus, name=t.label).remote(threads, t.fn, *t.args): t
            for t in tasks
        }
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                task = pending.pop(ref)
                try:
                    result = ray.get(ref)
                except ray.exceptions.RayError as e:  # raised in the point, or its worker died
                    failed(task, e)
                    continue
                finished(task, result)
    finally:
        if started:  # a cluster joined keeps running; a local Ray started here goes down
            ray.shutdown()
