"""Where trials run: the results file (append, fsync, repair), the lock, the local process pool
(spawned workers with a per-trial timeout) and Ray.
"""
from __future__ import annotations

import contextlib
import json
import logging
import os
import time
from collections import deque
from collections.abc import Iterator
from pathlib import Path

from cell.core.util import first_line
from cell.experiments.spec import WORKER_ENV, ExperimentError
from cell.experiments.trial import crash_record, execute_trial

log = logging.getLogger(__name__)

__all__ = [
    "read_results",
]

# =========================================================================================== results file
def read_results(path: str | os.PathLike, repair: bool = False) -> list[dict]:
    """Records of a results JSONL file (last record per id wins). An incomplete last line (a run killed
    mid-write) is ignored, and cut off when ``repair`` is set; other unreadable lines are skipped."""
    path = Path(path)
    if not path.exists():
        return []
    raw = path.read_bytes()
    cut = raw.rfind(b"\n") + 1
    if cut < len(raw):
        log.warning("%s: ignoring an incomplete last line (%d bytes)", path, len(raw) - cut)
        if repair:
            with open(path, "r+b") as fh:
                fh.truncate(cut)
                fh.flush()
                os.fsync(fh.fileno())
    out: dict[str, dict] = {}
    for n, line in enumerate(raw[:cut].splitlines(), 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            tid = rec["id"]
        except (ValueError, KeyError, TypeError):
            log.warning("%s:%d: unreadable record skipped", path, n)
            continue
        if tid in out:
            log.warning("%s:%d: trial %s appears twice; keeping the later record", path, n, tid)
        out[tid] = rec
    return list(out.values())


class ResultsWriter:
    """Appends records to the JSONL file: one line each, flushed and fsynced before the next."""

    def __init__(self, path: Path):
        self.fh = open(path, "ab")

    def write(self, rec: dict) -> None:
        self.fh.write((json.dumps(rec, sort_keys=True, allow_nan=False) + "\n").encode())
        self.fh.flush()
        os.fsync(self.fh.fileno())

    def close(self) -> None:
        self.fh.close()


@contextlib.contextmanager
def lock_results(out: Path):
    import fcntl

    fh = open(out / ".lock", "w")
    try:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ExperimentError(f"{out} is in use by another run of an experiment") from None
        yield
    finally:
        fh.close()


# =========================================================================================== backends
def silence_pybullet_banner() -> None:
    """Import pybullet with its build banner silenced (see cell.sim.bullet: the one place that does it)."""
    from cell.sim.bullet import import_pybullet

    import_pybullet()


def _worker_main(conn, trial_fn_path: str | None) -> None:
    """Worker process loop: receive (index, spec dict, known plan keys), send (index, (record, extras));
    None ends it."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 1)       # workers print nothing on stdout (PyBullet's C-level messages)
        os.close(devnull)
    except OSError:
        pass
    silence_pybullet_banner()
    logging.basicConfig(level=logging.WARNING, format="worker %(process)d: %(levelname)s %(name)s: %(message)s")
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            return
        if task is None:
            return
        i, spec, have = task
        out = execute_trial(spec, trial_fn_path, have)
        try:
            conn.send((i, out))
        except (BrokenPipeError, OSError):
            return


class _Proc:
    def __init__(self, ctx, trial_fn_path):
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker_main, args=(child, trial_fn_path), daemon=True)
        self.proc.start()
        child.close()
        self.task = None      # (index, spec dict)
        self.started = 0.0

    def give(self, task, have) -> None:
        self.task = task
        self.started = time.monotonic()
        self.conn.send((task[0], task[1], frozenset(have)))

    def stop(self, kill: bool = False) -> None:
        if kill:
            self.proc.kill()
        else:
            try:
                self.conn.send(None)
            except (BrokenPipeError, OSError):
                pass
        self.proc.join(timeout=5)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(timeout=5)
        self.conn.close()


def local_backend(tasks: list, workers: int, trial_fn_path: str | None, timeout: float | None,
                   have: set) -> Iterator[tuple[dict, dict]]:
    """Run tasks (spec dicts) on ``workers`` spawned processes; yields (record, extras) as they finish.
    A worker that dies or exceeds ``timeout`` (wall seconds) yields an error record for its trial and
    is replaced. ``have``: plan keys whose maps the caller holds (read at each dispatch)."""
    import multiprocessing as mp
    from multiprocessing.connection import wait

    if workers == 0:
        for spec in tasks:
            yield execute_trial(spec, trial_fn_path, frozenset(have))
        return
    for k, v in WORKER_ENV.items():
        os.environ.setdefault(k, v)
    ctx = mp.get_context("spawn")
    queue = deque(enumerate(tasks))
    procs = [_Proc(ctx, trial_fn_path) for _ in range(min(workers, len(tasks)))]
    try:
        for w in procs:
            if queue:
                w.give(queue.popleft(), have)
        while any(w.task is not None for w in procs):
            busy = [w for w in procs if w.task is not None]
            ready = set(wait([w.conn for w in busy] + [w.proc.sentinel for w in busy], timeout=1.0))
            for idx, w in enumerate(list(procs)):
                if w.task is None:
                    continue
                result = None
                if w.conn in ready:
                    try:
                        _, result = w.conn.recv()
                    except (EOFError, OSError):
                        result = None
                if result is None and (w.conn in ready or w.proc.sentinel in ready):
                    w.proc.join(timeout=5)
                    code = w.proc.exitcode
                    result = (crash_record(w.task[1], f"worker process died (exit code {code}) while running this trial"), {})
                    w.task = None
                    w.stop(kill=True)
                    w = procs[idx] = _Proc(ctx, trial_fn_path)
                elif result is None and timeout is not None and time.monotonic() - w.started > timeout:
                    result = (crash_record(w.task[1], f"trial timed out after {timeout:g} s (worker killed)"), {})
                    w.task = None
                    w.stop(kill=True)
                    w = procs[idx] = _Proc(ctx, trial_fn_path)
                if result is not None:
                    w.task = None
                    yield result
                    if queue:
                        w.give(queue.popleft(), have)
    finally:
        for w in procs:
            w.stop(kill=w.task is not None)


def import_ray():
    try:
        import ray
    except ImportError:
        raise ExperimentError("the ray backend needs the 'ray' package: pip install 'caging-pick-cell[ray]'") from None
    return ray


def ray_backend(tasks: list, workers: int | None, trial_fn_path: str | None, timeout: float | None,
                 address: str | None, have: set) -> Iterator[tuple[dict, dict]]:
    """Run tasks as Ray tasks (one CPU each) on a local Ray instance (``workers`` CPUs) or the cluster at
    ``address``; yields (record, extras) as they finish. Failed or timed-out tasks yield error records."""
    ray = import_ray()
    started = False
    if not ray.is_initialized():
        kw = dict(include_dashboard=False, log_to_driver=False, runtime_env={"env_vars": dict(WORKER_ENV)})
        if address:
            ray.init(address=address, **kw)
        else:
            ray.init(num_cpus=workers or os.cpu_count(), object_store_memory=200 * 1024 ** 2, **kw)
        started = True
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(_ray_execute)
        cpus = int(ray.cluster_resources().get("CPU", workers or 1))
        window = max(1, 2 * cpus)
        queue = deque(tasks)
        flight: dict = {}
        while queue or flight:
            while queue and len(flight) < window:
                spec = queue.popleft()
                flight[remote.remote(spec, trial_fn_path, frozenset(have))] = (spec, time.monotonic())
            ready, _ = ray.wait(list(flight), num_returns=1, timeout=1.0)
            for ref in ready:
                spec, _t = flight.pop(ref)
                try:
                    yield ray.get(ref)
                except Exception as exc:  # RayTaskError, WorkerCrashedError, TaskCancelledError
                    yield crash_record(spec, f"ray task failed: {type(exc).__name__}: {first_line(exc, empty='')}"), {}
            if timeout is not None:
                now = time.monotonic()
                for ref, (spec, t0) in list(flight.items()):
                    if now - t0 > timeout + 2 * len(flight):   # queued tasks wait: be generous
                        ray.cancel(ref, force=True)
                        flight.pop(ref)
                        yield crash_record(spec, f"trial timed out after {timeout:g} s (ray task cancelled)"), {}
    finally:
        if started:
            ray.shutdown()


def _ray_execute(spec: dict, trial_fn_path: str | None, have: frozenset):
    silence_pybullet_banner()
    return execute_trial(spec, trial_fn_path, have)


# =========================================================================================== runner
