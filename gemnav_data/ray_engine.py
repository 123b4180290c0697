"""``extract --engine ray``: one Ray task per recording (the optional extra ``ray``).

Each task runs :func:`gemnav_data.extract.process_bag` on a cluster node, exactly as a local
worker process does: it writes its trajectories and completion marker into the shared output
(``--out`` must be one filesystem path every node sees at the same place: NFS, a cluster
filesystem, or the one disk of a single machine), and returns its report row. The driver writes
the index and the report as ``--engine local`` does, so the results are the same bytes. A task
runs in the driver's working directory (so relative paths name the same files; the shared
filesystem must be mounted at the same path on every node). A task whose worker dies is
retried once by Ray (``max_retries=1``); a bad recording is a report row,
never an exception, as locally. Progress is printed as recordings finish.

Ray is imported only here, and only when ``--engine ray`` is asked for.
"""

from __future__ import annotations

import os
import socket
import sys
import time
from typing import TYPE_CHECKING, Any

from gemnav_data.errors import EXIT_RUNTIME, GemNavDataError

if TYPE_CHECKING:
    from gemnav_data.extract import BagJob

CONNECT_TIMEOUT_S = 10.0


def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise GemNavDataError(
            "extract --engine ray needs Ray: pip install 'gemnav[ray]' (or pip install ray); "
            "or use --engine local") from None
    return ray


def check_address(address: str, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
    """Refuse, within ``timeout_s``, a cluster address whose port does not answer."""
    if address in ("", "auto", "local"):
        return
    hostport = address.split("://", 1)[-1]
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit():
        raise GemNavDataError(f"--ray-address {address!r}: expected HOST:PORT (the head node's "
                              "GCS address, e.g. 10.0.0.5:6379) or ray://HOST:PORT")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
            pass
    except OSError as exc:
        raise GemNavDataError(
            f"--ray-address {address}: no Ray head answers there ({exc.strerror or exc}); "
            "start one with `ray start --head` or check the address",
            exit_status=EXIT_RUNTIME) from None


def _task(job: BagJob, cwd: str) -> dict[str, Any]:
    """process_bag in the driver's working directory (relative paths mean the same files)."""
    from gemnav_data.extract import process_bag

    os.chdir(cwd)
    return process_bag(job, 0)


def run_jobs_ray(jobs: list[BagJob], address: str | None) -> list[dict[str, Any]]:
    """Every job's report row, in job order, one Ray task per recording."""
    ray = _import_ray()
    if address:
        check_address(address)
    started_here = not ray.is_initialized()
    if started_here:
        try:
            ray.init(address=address or None, log_to_driver=False, include_dashboard=False,
                     logging_level="ERROR")
        except Exception as exc:  # ConnectionError, RuntimeError, TimeoutError ...
            raise GemNavDataError(f"--ray-address {address or '(local)'}: cannot join the Ray "
                                  f"cluster ({type(exc).__name__}: {exc})",
                                  exit_status=EXIT_RUNTIME) from exc
    try:
        task = ray.remote(max_retries=1)(_task)
        refs = [task.remote(j, os.getcwd()) for j in jobs]
        where = {r: i for i, r in enumerate(refs)}
        rows: list[dict[str, Any] | None] = [None] * len(jobs)
        pending, t0 = list(refs), time.monotonic()
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for r in done:
                i = where[r]
                try:
                    row: dict[str, Any] = ray.get(r)
                except Exception as exc:  # the task died twice: only its recording is lost
                    row = {"source": jobs[i].source, "group": jobs[i].group,
                           "status": "skipped",
                           "reason": f"{jobs[i].path}: Ray task failed twice "
                           f"({type(exc).__name__}: {str(exc)[:200]})"}
                rows[i] = row
                print(f"extract [ray]: {len(jobs) - len(pending)}/{len(jobs)} recordings done "
                      f"({jobs[i].group}: {row['status']}, {time.monotonic() - t0:.1f} s)",
                      file=sys.stderr)
        return [r for r in rows if r is not None]
    finally:
        if started_here:
            ray.shutdown()
