"""``run_cases``: map seeded cases over dask.distributed, one result file per case, merged at the end."""

from __future__ import annotations

import json
import os
import re
import socket
import time
import traceback
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from carmnav._atomic import atomic_write, ensure_folder
from carmnav.errors import InputError
from carmnav.io import to_jsonable

__all__ = ["BatchResult", "CaseRecord", "connect", "run_cases", "read_results", "CASES_FOLDER", "MERGED_FILE"]

CASES_FOLDER = "cases"
MERGED_FILE = "results.jsonl"
_CASE_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,127}$")


@dataclass(frozen=True)
class CaseRecord:
    """One case's outcome: ``status`` "ok" (``result`` the case function's JSON-able dict) or "failed"
    (``error`` "Type: message", ``traceback`` the worker's text). ``time_s`` wall time of the case on its worker
    (s); ``worker`` the host and process id that ran it."""

    case_id: str
    status: str
    params: dict
    result: dict | None = None
    error: str | None = None
    traceback: str | None = None
    time_s: float = 0.0
    worker: str = ""

    def to_dict(self) -> dict:
        return {"version": 1, "case_id": self.case_id, "status": self.status, "params": self.params,
                "result": self.result, "error": self.error, "traceback": self.traceback, "time_s": self.time_s,
                "worker": self.worker}

    @classmethod
    def from_dict(cls, d: dict) -> CaseRecord:
        return cls(d["case_id"], d["status"], d.get("params") or {}, d.get("result"), d.get("error"),
                   d.get("traceback"), float(d.get("time_s") or 0.0), d.get("worker") or "")


@dataclass
class BatchResult:
    """All cases in input order; ``ran`` the case ids computed in this call, ``skipped`` those found finished in
    the results folder; ``wall_s`` the call's wall time (s), cluster start included; ``workers`` the number of
    workers the scheduler had."""

    records: list[CaseRecord]
    folder: Path
    ran: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    wall_s: float = 0.0
    workers: int = 0

    @property
    def failed(self) -> list[CaseRecord]:
        return [r for r in self.records if r.status != "ok"]

    @property
    def ok(self) -> list[CaseRecord]:
        return [r for r in self.records if r.status == "ok"]

    def results(self) -> dict[str, dict]:
        """case id -> result dict of the successful cases."""
        return {r.case_id: r.result for r in self.ok}


def _run_one(case_fn, case_id: str, params: dict) -> dict:
    """Run one case on a worker; an exception becomes a failed record (the other cases go on)."""
    t0 = time.perf_counter()
    worker = f"{socket.gethostname()}:{os.getpid()}"
    try:
        result = case_fn(**params)
        if not isinstance(result, dict):
            raise TypeError(f"the case function returned {type(result).__name__}, not a dict")
        result = to_jsonable(result)  # NumPy scalars and arrays to Python, NaN and inf to None
        json.dumps(result, allow_nan=False)  # JSON-able, or the case fails here rather than at the write
        return CaseRecord(case_id, "ok", params, result, time_s=time.perf_counter() - t0, worker=worker).to_dict()
    except Exception as e:  # noqa: BLE001 - recorded, reported, and the batch goes on
        return CaseRecord(case_id, "failed", params, None, f"{type(e).__name__}: {e}", traceback.format_exc(),
                          time.perf_counter() - t0, worker).to_dict()


def _case_path(folder: Path, case_id: str) -> Path:
    return folder / CASES_FOLDER / f"{case_id}.json"


def _write_record(folder: Path, rec: dict) -> None:
    text = json.dumps(rec, indent=1, allow_nan=False)
    atomic_write(_case_path(folder, rec["case_id"]), lambda tmp: Path(tmp).write_text(text), suffix=".json")


def _read_record(path: Path) -> CaseRecord | None:
    """A finished case's record, or None when the file is absent or unreadable (then the case is run again)."""
    try:
        d = json.loads(path.read_text())
        return CaseRecord.from_dict(d) if d.get("version") == 1 else None
    except (OSError, ValueError, KeyError, TypeError):
        return None


def read_results(folder) -> list[CaseRecord]:
    """The case records in a results folder (``folder/cases/*.json``), sorted by case id."""
    folder = Path(folder)
    recs = [_read_record(p) for p in sorted((folder / CASES_FOLDER).glob("*.json")) if not p.name.startswith(".")]
    return [r for r in recs if r is not None]


def _normalise_cases(cases) -> list[tuple[str, dict]]:
    items = list(cases.items()) if isinstance(cases, dict) else list(cases)
    out, seen = [], set()
    for item in items:
        try:
            case_id, params = item
        except (TypeError, ValueError):
            raise InputError("cases must be (case_id, params dict) pairs or a dict case_id -> params") from None
        case_id = str(case_id)
        if not _CASE_ID.match(case_id):
            raise InputError(f"case id {case_id!r}: use letters, digits, '_', '-', '.' (it names a file)")
        if case_id in seen:
            raise InputError(f"case id {case_id!r} appears twice")
        if not isinstance(params, dict):
            raise InputError(f"case {case_id}: params must be a dict of keyword arguments")
        try:
            json.dumps(params, allow_nan=False)
        except (TypeError, ValueError) as e:
            raise InputError(f"case {case_id}: params are not JSON-able ({e})") from None
        seen.add(case_id)
        out.append((case_id, json.loads(json.dumps(params))))  # as it reads back from its file
    return out


def _check_scheduler(scheduler) -> None:
    if scheduler != "local" and not re.match(r"^(tcp|tls|inproc|ucx)://[^/\s]+$", str(scheduler)):
        raise InputError(f"scheduler {scheduler!r}: give 'local' or an address like tcp://host:8786")


def connect(scheduler: str = "local", *, workers: int = 2, processes: bool = True, threads_per_worker: int = 1,
            timeout_s: float = 10.0):
    """A ``(client, cluster)`` pair: ``"local"`` starts a LocalCluster of ``workers`` processes (threads with
    ``processes=False``), one thread each; ``"tcp://host:port"`` connects to a running scheduler (``cluster``
    None). A scheduler that does not answer within ``timeout_s`` raises :class:`~carmnav.errors.InputError`."""
    from distributed import Client, LocalCluster

    if scheduler == "local":
        if int(workers) < 1:
            raise InputError(f"workers must be >= 1, got {workers}")
        cluster = LocalCluster(n_workers=int(workers), threads_per_worker=int(threads_per_worker),
                               processes=processes, dashboard_address=":0")
        return Client(cluster), cluster
    _check_scheduler(scheduler)
    try:
        client = Client(scheduler, timeout=f"{timeout_s}s")
    except (OSError, TimeoutError) as e:
        raise InputError(f"scheduler {scheduler} did not answer within {timeout_s:g} s ({type(e).__name__}); "
                         "start it (dask scheduler) or use --scheduler local; nothing was run") from None
    except Exception as e:  # noqa: BLE001 - something answered, but not the dask protocol (seen: MemoryError)
        raise InputError(f"scheduler {scheduler} answered but not as a dask scheduler ({type(e).__name__}); "
                         "check the address and port; nothing was run") from None
    return client, None


def run_cases(case_fn, cases, folder, *, scheduler: str = "local", workers: int = 2, processes: bool = True,
              threads_per_worker: int = 1, client=None, retry_failed: bool = True, progress: bool = True,
              timeout_s: float = 10.0, case_timeout_s: float | None = None) -> BatchResult:
    """Run ``case_fn(**params)`` for every ``(case_id, params)`` of ``cases`` on dask.distributed.

    case_fn : a picklable function (module level) returning a JSON-able dict; it runs on the workers.
    cases : a dict case_id -> params or (case_id, params) pairs; params JSON-able keyword arguments.
    folder : the results folder. Each case is written to ``folder/cases/<case_id>.json`` (atomically) as soon as
        it finishes, so an interrupted batch loses only the running cases; cases whose file already says "ok"
        are skipped (and failed ones too unless ``retry_failed``). At the end ``folder/results.jsonl`` holds one
        JSON line per case, in input order.
    scheduler, workers, processes, threads_per_worker, timeout_s : see :func:`connect`; ``client`` an existing
        distributed Client to use instead (not closed).
    case_timeout_s : a case still running this many seconds after it was handed to a worker is recorded as
        failed ("CaseTimeout: ...") and its worker restarted where the cluster has nannies (processes), so a
        hung case cannot stall the batch; None (default) waits for every case.
    A case that raises is recorded as failed with its error; the others go on.
    """
    t0 = time.perf_counter()
    if case_timeout_s is not None and not (np.isfinite(case_timeout_s) and case_timeout_s > 0):
        raise InputError(f"case_timeout_s must be a positive number of seconds or None, got {case_timeout_s}")
    if client is None:
        _check_scheduler(scheduler)
    items = _normalise_cases(cases)
    folder = ensure_folder(folder, "results folder")
    ensure_folder(folder / CASES_FOLDER, "results folder")
    records: dict[str, CaseRecord] = {}
    todo = []
    for case_id, params in items:
        rec = _read_record(_case_path(folder, case_id))
        if rec is not None and rec.params == params and (rec.status == "ok" or not retry_failed):
            records[case_id] = rec
        else:
            todo.append((case_id, params))
    ran = [c for c, _ in todo]
    n_workers = 0
    if todo:
        own = client is None
        if own:
            client, cluster = connect(scheduler, workers=workers, processes=processes,
                                      threads_per_worker=threads_per_worker, timeout_s=timeout_s)
        try:
            n_workers = len(client.scheduler_info().get("workers", {}))
            _map(client, case_fn, todo, folder, records, progress, case_timeout_s)
        finally:
            if own:
                client.close()
                if cluster is not None:
                    cluster.close()
    ordered = [records[c] for c, _ in items]
    lines = "".join(json.dumps(r.to_dict(), allow_nan=False) + "\n" for r in ordered)
    atomic_write(folder / MERGED_FILE, lambda tmp: Path(tmp).write_text(lines), suffix=".jsonl")
    return BatchResult(ordered, folder, ran, [c for c, _ in items if c not in ran], time.perf_counter() - t0,
                       n_workers)


def _threads(client) -> int:
    """The cluster's worker threads now (at least 1)."""
    workers = client.scheduler_info().get("workers", {})
    return max(1, sum(int(w.get("nthreads", 1)) for w in workers.values()))


_POLL_S = 0.5  # how often the client looks at the clock while cases run (only with a case timeout)


def _map(client, case_fn, todo, folder: Path, records: dict, progress: bool, case_timeout_s=None) -> None:
    """Keep one case per worker thread in flight (so a worker that dies takes only the case it ran, and workers
    that join later get cases too); write each record as its future completes (a lost worker: the case fails);
    with ``case_timeout_s``, a case running longer fails and its worker is restarted."""
    from distributed import wait

    pending = list(reversed(todo))
    futures = {}  # future -> (case id, params, time handed out)

    def submit_more():
        while pending and len(futures) < _threads(client):
            c, p = pending.pop()
            fut = client.submit(_run_one, case_fn, c, p, key=f"carmnav-case-{uuid.uuid4().hex}", pure=False)
            futures[fut] = (c, p, time.monotonic())

    def finish(c, rec):
        _write_record(folder, rec)
        records[c] = CaseRecord.from_dict(rec)
        if bar is not None:
            bar.advance(rec["status"] == "ok")

    bar = _progress(len(todo)) if progress else None
    try:
        submit_more()
        while futures:
            try:
                finished = wait(list(futures), timeout=_POLL_S if case_timeout_s else None,
                                return_when="FIRST_COMPLETED").done
            except TimeoutError:
                finished = set()
            for fut in finished:
                c, p, _ = futures.pop(fut)
                try:
                    rec = fut.result()
                except Exception as e:  # noqa: BLE001 - e.g. KilledWorker: the worker died running this case
                    rec = CaseRecord(c, "failed", p, None, f"{type(e).__name__}: {e}", None).to_dict()
                finish(c, rec)
            if case_timeout_s:
                now = time.monotonic()
                late = [f for f, (_, _, t) in futures.items() if now - t > case_timeout_s]
                if late:
                    _drop_late(client, late)
                for fut in late:
                    c, p, t = futures.pop(fut)
                    finish(c, CaseRecord(c, "failed", p, None, f"CaseTimeout: still running after "
                                         f"{now - t:.1f} s (case_timeout_s {case_timeout_s:g})", None,
                                         now - t).to_dict())
            submit_more()
    finally:
        if bar is not None:
            bar.close()


def _drop_late(client, late) -> None:
    """Cancel the futures of cases past their timeout and restart the workers running them (a thread cannot be
    stopped; a worker without a nanny cannot be restarted and keeps the case's thread until it returns)."""
    keys = {f.key for f in late}
    busy = [w for w, ks in client.processing().items() if keys & set(ks)]
    client.cancel(late, force=True)
    if busy:
        try:
            client.restart_workers(busy, raise_for_error=False)
        except Exception:  # noqa: BLE001 - no nanny (threads) or already gone: the cancel above is all there is
            pass


class _progress:
    """A rich progress bar on stderr: cases done of total, failures counted."""

    def __init__(self, total: int):
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        self._failed = 0
        self._p = Progress(TextColumn("cases"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[f]}"),
                           TimeElapsedColumn(), console=Console(stderr=True), transient=False)
        self._task = self._p.add_task("cases", total=total, f="")
        self._p.start()

    def advance(self, ok: bool) -> None:
        self._failed += not ok
        self._p.update(self._task, advance=1, f=f"{self._failed} failed" if self._failed else "")

    def close(self) -> None:
        self._p.stop()
