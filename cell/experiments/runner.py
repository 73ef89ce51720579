"""Running an experiment: :func:`run_experiment` expands the grid, skips trials already in the
results file, runs the rest on a backend and writes the summary, metrics and figures.
"""
from __future__ import annotations

import json
import logging
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cell.core.util import first_line
from cell.experiments.backends import ResultsWriter, import_ray, local_backend, lock_results, ray_backend, read_results
from cell.experiments.objects import OBJECTS_CSV, object_metrics, write_object_summary
from cell.experiments.results import headline, write_summary
from cell.experiments.schema import Experiment, load_experiment
from cell.experiments.spec import METRICS_FILE, PLANS_DIR, RESULTS_FILE, SUMMARY_FILE, ExperimentError, canonical
from cell.experiments.trial import import_callable

log = logging.getLogger(__name__)

__all__ = [
    "run_experiment", "RunResult",
]

@dataclass(frozen=True)
class RunResult:
    """What a run did: total trials of the experiment, already done before, run now, errors among those
    run now, wall seconds of the run, and the output files."""

    total: int
    skipped: int
    ran: int
    errors: int
    wall_s: float
    results: Path
    summary: Path
    figures: tuple[Path, ...] = ()

    @property
    def trials_per_minute(self) -> float:
        return 60.0 * self.ran / self.wall_s if self.wall_s > 0 else float("nan")


def run_experiment(experiment: Experiment | str | os.PathLike, out: str | os.PathLike, *, workers: int | None = None,
                   backend: str = "local", address: str | None = None, retry_failed: bool = False,
                   limit: int | None = None, progress: bool | None = None, figures: bool = True,
                   trial_fn: str | None = None) -> RunResult:
    """Run the experiment's missing trials and write results.jsonl, summary.csv, metrics.json, plans/ and
    the figures into ``out``.

    workers: worker processes (local) or CPUs of a local Ray instance (default: the config's [run] workers,
    else os.cpu_count()); 0 runs the trials in this process (local backend only). backend: 'local' or
    'ray' (``address``: an existing Ray cluster). retry_failed: rerun trials whose record has an error
    (their old records are removed first). limit: run at most this many of the missing trials.
    progress: tqdm bar (None: only on a terminal). trial_fn: 'module:function' replacing the trial body
    (tests). Resuming: trials whose id is in results.jsonl are skipped, so a killed run continues where
    it stopped, and nothing is lost or duplicated."""
    if not isinstance(experiment, Experiment):
        experiment = load_experiment(experiment)
    if backend not in ("local", "ray"):
        raise ExperimentError(f"backend must be 'local' or 'ray', got {backend!r}")
    if address and backend != "ray":
        raise ExperimentError("--address applies only to the ray backend")
    if backend == "ray":
        import_ray()
    if workers is None:
        workers = experiment.workers if experiment.workers is not None else (os.cpu_count() or 1)
    if workers < 0 or (backend == "ray" and workers == 0):
        raise ExperimentError(f"workers must be >= {1 if backend == 'ray' else 0}, got {workers}")
    if limit is not None and limit < 0:
        raise ExperimentError(f"limit must be >= 0, got {limit}")
    if trial_fn is not None:
        try:
            import_callable(trial_fn)
        except ExperimentError:
            raise
        except Exception as exc:
            raise ExperimentError(f"cannot import the trial function {trial_fn!r}: {first_line(exc, empty='')}") from None
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    res_path = out / RESULTS_FILE
    t_start = time.perf_counter()
    with lock_results(out):
        records = read_results(res_path, repair=True)
        if retry_failed:
            failed = {r["id"] for r in records if r.get("error")}
            if failed:
                records = [r for r in records if r["id"] not in failed]
                _rewrite(res_path, records)
                log.info("retrying %d failed trial(s)", len(failed))
        done = {r["id"] for r in records}
        wanted = {t.id for t in experiment.trials}
        foreign = done - wanted
        if foreign:
            log.warning("%s holds %d record(s) of trials not in this experiment (kept, left out of the summary)",
                        res_path, len(foreign))
        todo = [t for t in experiment.trials if t.id not in done]
        if limit is not None:
            todo = todo[:limit]
        skipped = len(wanted & done)
        (out / "experiment.json").write_text(json.dumps(
            {"name": experiment.name, "description": experiment.description, "source": experiment.source,
             "unit": experiment.unit, "bins": list(experiment.bins), "n_trials": len(experiment.trials)}, indent=1))
        log.info("%s: %d trials, %d done, %d to run on %s (%d workers)", experiment.name, len(experiment.trials),
                 skipped, len(todo), backend, workers)
        tasks = [t.to_dict() for t in todo]
        have = {f.stem for f in (out / PLANS_DIR).glob("*.npz") if not f.name.endswith(".tmp.npz")}
        if backend == "ray":
            stream = ray_backend(tasks, workers, trial_fn, experiment.trial_timeout, address, have)
        else:
            stream = local_backend(tasks, workers, trial_fn, experiment.trial_timeout, have)
        writer = ResultsWriter(res_path)
        bar = _progress(skipped + len(todo), skipped, progress, experiment.name)
        n_err = ran = 0
        t_run = time.perf_counter()
        try:
            for rec, extras in stream:
                writer.write(rec)
                ran += 1
                n_err += bool(rec.get("error"))
                for key, maps in extras.get("maps", {}).items():
                    if key not in have:
                        save_maps(out, key, maps)
                        have.add(key)
                bar.update(1)
                if rec.get("error"):
                    log.warning("trial %s crashed: %s", rec["id"], rec["error"])
        finally:
            writer.close()
            bar.close()
            if hasattr(stream, "close"):
                stream.close()
        wall = time.perf_counter() - t_run
        all_recs = [r for r in read_results(res_path) if r["id"] in wanted]
        summary = write_summary(all_recs, out / SUMMARY_FILE, experiment.bins, experiment.unit)
        metrics = headline(all_recs)
        metrics["run"] = {"backend": backend, "workers": workers, "ran": ran, "skipped": skipped, "errors": n_err,
                          "wall_s": wall, "trials_per_minute": 60.0 * ran / wall if wall > 0 else None,
                          "total_wall_s": time.perf_counter() - t_start}
        if ran == 0:      # a rerun over finished trials: keep the run that measured them
            previous = _previous_run(out / METRICS_FILE)
            if previous is not None:
                metrics["run"], metrics["last_rerun"] = previous, metrics["run"]
        several = len({str(r["spec"].get("object")) for r in all_recs}) > 1
        if several:       # a part library: per-object numbers, table and figures (cell.experiments.objects)
            metrics["objects"] = object_metrics(all_recs)
            write_object_summary(all_recs, out / OBJECTS_CSV)
        (out / METRICS_FILE).write_text(json.dumps(canonical(metrics), indent=1))
        figs: tuple = ()
        if figures and all_recs:
            from cell.experiments.plots import make_figures

            try:
                figs = tuple(make_figures(out, all_recs, experiment.unit, experiment.name, experiment.bins))
                if several:
                    from cell.experiments.objects import make_object_figures

                    figs += tuple(make_object_figures(out, all_recs, experiment.unit, experiment.name,
                                                      experiment.bins))
            except Exception as exc:   # figures must never lose a run's results
                log.warning("could not draw the figures: %s", exc, exc_info=True)
    return RunResult(len(experiment.trials), skipped, ran, n_err, wall, res_path, summary, figs)


def _previous_run(path: Path) -> dict | None:
    """The ``run`` block of an earlier metrics.json at ``path`` that ran trials (None: none, or unreadable)."""
    try:
        run = json.loads(path.read_text()).get("run")
    except (OSError, ValueError, AttributeError):
        return None
    return run if isinstance(run, dict) and run.get("ran") else None


def _rewrite(path: Path, records: list[dict]) -> None:
    tmp = path.with_suffix(".jsonl.tmp")
    with open(tmp, "wb") as fh:
        for r in records:
            fh.write((json.dumps(r, sort_keys=True, allow_nan=False) + "\n").encode())
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def save_maps(out: Path, key: str, maps: dict) -> None:
    d = out / PLANS_DIR
    d.mkdir(exist_ok=True)
    tmp = d / f"{key}.tmp.npz"
    np.savez_compressed(tmp, **{k: np.asarray(v) for k, v in maps.items()})
    os.replace(tmp, d / f"{key}.npz")


class _LogBar:
    """Progress as log lines when tqdm is off (stderr not a terminal): one INFO line each time another tenth
    of this run's trials is done (and at the end)."""

    def __init__(self, total, initial, name):
        self.total, self.n, self.name = total, initial, name
        self.t0 = time.perf_counter()
        self.start = initial
        self.tenths = 0          # tenths of this run's trials already logged

    def update(self, k):
        self.n += k
        todo = self.total - self.start
        done = self.n - self.start
        tenths = 10 if todo <= 0 or self.n >= self.total else (10 * done) // todo
        if tenths > self.tenths:
            self.tenths = tenths
            dt = time.perf_counter() - self.t0
            rate = done / dt if dt > 0 else 0.0
            eta = (self.total - self.n) / rate if rate > 0 else float("nan")
            log.info("%s: %d/%d trials (%d %%), %.1f trials/min, ETA %.0f s", self.name, self.n, self.total,
                     10 * tenths, 60 * rate, eta)

    def close(self):
        pass


def _progress(total: int, initial: int, progress: bool | None, name: str):
    use = sys.stderr.isatty() if progress is None else progress
    if use:
        from tqdm import tqdm

        return tqdm(total=total, initial=initial, desc=name, unit="trial", dynamic_ncols=True, smoothing=0.1)
    return _LogBar(total, initial, name)


