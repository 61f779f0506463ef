"""Fan-out of a scenario's independent runs: in this process, a local pool of worker processes, or a
Ray cluster (DESIGN.md section 9: no scheduler of our own).

Every kind of scenario flies its runs through `fan_out`: the scenario runner's plans
(`hil.bench.runner`), the swarm missions' (variant, seed) runs (`hil.bench.swarm_mission`) and the
exploration flights (`hil.bench.exploration_scenario`). A job is a top-level function of one picklable
argument, so the three ways call the same code on the same values: a pool worker is started with
`spawn` (a forked child would inherit the parent's threads, a progress bar or a logger, mid-state) and
Ray serialises the argument the same way. Each run takes its randomness from its own seed, so the
number of workers changes the wall time only, never a result.

Results come back as they finish, each with the index of its item, so a caller can print progress at
once and still write its metrics in the plan's order (`in_order`).

Bad options are refused before anything flies, naming the flag: fewer than one worker, a Ray address
that does not parse or where no cluster answers (ray.init would retry for a minute).
"""

from __future__ import annotations

import concurrent.futures
import logging
import multiprocessing
import socket
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Final, TypeVar
from urllib.parse import urlsplit

from hil.errors import ConfigError

T = TypeVar("T")
R = TypeVar("R")

RAY_PROBE_TIMEOUT_S: Final = 3.0


class BenchError(ConfigError):
    """A bench run cannot start (bad output directory, unreachable Ray address, bad option)."""


def parse_ray_address(address: str) -> tuple[str, int]:
    """host and port of "HOST:PORT" or "ray://HOST:PORT"; BenchError names the bad value."""
    url = urlsplit(address if "://" in address else f"gcs://{address}")
    try:
        port = url.port
    except ValueError:  # a port that is not a number, or out of range
        port = None
    if url.scheme not in ("gcs", "ray") or not url.hostname or port is None:
        raise BenchError(f"--ray {address!r}: expected HOST:PORT (a Ray head's GCS) or ray://HOST:PORT")
    return url.hostname, port


def probe_ray(address: str) -> None:
    """Fail fast and clearly when nothing listens at the address."""
    host, port = parse_ray_address(address)
    try:
        with socket.create_connection((host, port), timeout=RAY_PROBE_TIMEOUT_S):
            pass
    except OSError as exc:
        raise BenchError(
            f"--ray {address}: no Ray cluster answers at {host}:{port} "
            f"({exc.strerror or exc}); start one with `ray start --head` or drop --ray"
        ) from None


def check_fan_out(workers: int, ray_address: str | None) -> None:
    """The fan-out options, refused by flag before a run starts (BenchError)."""
    if workers < 1:
        raise BenchError(f"--workers {workers}: must be at least 1")
    if ray_address is not None:
        probe_ray(ray_address)


def fan_out(
    job: Callable[[T], R], items: Sequence[T], *, workers: int = 1, ray_address: str | None = None
) -> Iterator[tuple[int, R]]:
    """(index, job(item)) for every item, as each finishes: on the Ray cluster at `ray_address` when
    given, else in `workers` local processes (in this process for 1, or for a single item). An
    exception in a job is raised here, as in a serial loop; callers that fly on after a failed run
    catch it inside the job."""
    check_fan_out(workers, ray_address)
    if ray_address is not None:
        yield from _ray(job, items, ray_address)
    elif workers > 1 and len(items) > 1:
        yield from _pool(job, items, min(workers, len(items)))
    else:
        for i, item in enumerate(items):
            yield i, job(item)


def in_order(results: Iterable[tuple[int, R]]) -> list[R]:
    """`fan_out`'s results in the order of its items."""
    return [r for _, r in sorted(results, key=lambda ir: ir[0])]


def fan_out_in_order(
    job: Callable[[T], R],
    items: Sequence[T],
    *,
    workers: int = 1,
    ray_address: str | None = None,
    on_result: Callable[[int, R], None] | None = None,
) -> list[R]:
    """Every job(item) by `fan_out`, in the order of the items whatever order they finish in;
    `on_result(index, result)` sees each as it lands (a progress line)."""
    done: list[tuple[int, R]] = []
    for i, r in fan_out(job, items, workers=workers, ray_address=ray_address):
        done.append((i, r))
        if on_result is not None:
            on_result(i, r)
    return in_order(done)


def _pool(job: Callable[[T], R], items: Sequence[T], workers: int) -> Iterator[tuple[int, R]]:
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        futures = {pool.submit(job, item): i for i, item in enumerate(items)}
        for fut in concurrent.futures.as_completed(futures):
            yield futures[fut], fut.result()


def _ray(job: Callable[[T], R], items: Sequence[T], address: str) -> Iterator[tuple[int, R]]:
    import ray

    try:
        ray.init(address=address, logging_level=logging.WARNING, log_to_driver=False)
    except Exception as exc:
        raise BenchError(f"--ray {address}: cannot connect: {type(exc).__name__}: {exc}") from None
    try:
        remote = ray.remote(num_cpus=1)(job)
        index = {remote.remote(item): i for i, item in enumerate(items)}
        pending = list(index)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield index[done[0]], ray.get(done[0])
    finally:
        ray.shutdown()
