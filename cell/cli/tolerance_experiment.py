"""Run an error-tolerance experiment of the simulated caging cell from a TOML config: the ``cell-experiment``
command (``python scripts/tolerance_experiment.py`` is the same command).

    cell-experiment configs/quick.toml                 # -> out/experiments/quick/
    cell-experiment configs/quick.toml --out /tmp/q --workers 2
    cell-experiment configs/quick.toml --backend ray [--address HOST:PORT]

Results stream to OUT/results.jsonl as trials finish (a rerun skips the trials already there, so a
killed run resumes); OUT/summary.csv (per strategy, condition and displacement bin), OUT/metrics.json
(headline numbers) and the figures (OUT/success_vs_displacement.png, tolerance_region.png,
confusion.png; over several objects also OUT/objects.csv, OUT/objects.png and OUT/objects/<object>/) are
rewritten at the end. Exit status: 0 done (even if some trials crashed: they are
recorded with their error), 2 a bad config or argument (one line ``error: ...`` on stderr).
Everything lives in cell.experiments; this command parses arguments and prints. A shipped config named by its
repository path (``configs/quick.toml``) is found from any working directory (cell.core.resources.resolve).
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from cell.core import resources
from cell.experiments.backends import silence_pybullet_banner
from cell.experiments.runner import run_experiment
from cell.experiments.schema import load_experiment
from cell.experiments.spec import ExperimentError

silence_pybullet_banner()   # pybullet prints its build time at import: keep stdout/stderr for this command


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line on stderr, status 2
        sys.stderr.write(f"error: {message}\n")
        raise SystemExit(2)


def _parser() -> argparse.ArgumentParser:
    ap = _Parser(description="Run the trials of an error-tolerance experiment (caging against baselines, "
                             "prediction against physics) and write results, summary and figures.")
    ap.add_argument("config", help="experiment TOML file (see configs/quick.toml)")
    ap.add_argument("--out", default=None, help="output directory (default: out/experiments/<config name>)")
    ap.add_argument("--workers", type=int, default=None,
                    help="worker processes (local) or CPUs of a local Ray instance; default: the config's "
                         "[run] workers, else all cores; 0 runs in this process")
    ap.add_argument("--backend", choices=("local", "ray"), default="local")
    ap.add_argument("--address", default=None, help="Ray cluster address (with --backend ray)")
    ap.add_argument("--retry-failed", action="store_true", help="rerun trials recorded with an error")
    ap.add_argument("--limit", type=int, default=None, help="run at most this many of the missing trials")
    ap.add_argument("--no-figures", action="store_true", help="skip the figures")
    ap.add_argument("--progress", dest="progress", action="store_true", default=None,
                    help="always show the progress bar (default: only on a terminal)")
    ap.add_argument("--no-progress", dest="progress", action="store_false")
    ap.add_argument("-v", "--verbose", action="store_true")
    return ap


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(message)s")
    if not args.verbose:
        logging.getLogger("cell.experiments").setLevel(logging.INFO)
    try:
        exp = load_experiment(resources.resolve(args.config))
        out = Path(args.out) if args.out else Path("out") / "experiments" / exp.name
        res = run_experiment(exp, out, workers=args.workers, backend=args.backend, address=args.address,
                             retry_failed=args.retry_failed, limit=args.limit, progress=args.progress,
                             figures=not args.no_figures)
    except ExperimentError as exc:
        sys.stderr.write(f"error: {exc}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("interrupted: finished trials are saved; rerun the same command to resume\n")
        return 130
    metrics = json.loads((out / "metrics.json").read_text())
    print(f"{exp.name}: {res.total} trials, {res.skipped} already done, {res.ran} run now "
          f"({res.errors} crashed) in {res.wall_s:.1f} s = {res.trials_per_minute:.1f} trials/min")
    for s, m in metrics["strategies"].items():
        fmt = lambda v: "-" if v is None else f"{v:.1%}"  # noqa: E731
        print(f"  {s:7s} n={m['n']:4d}  success {fmt(m['success_rate'])}, inside the tolerance ball "
              f"{fmt(m['success_in_ball'])} (n={m['n_in_ball']}), inside the predicted region "
              f"{fmt(m['success_in_region'])} (n={m['n_in_region']}), prediction agrees {fmt(m['agreement'])}")
        if m.get("n_certain"):
            print(f"          certain predictions {m['n_certain']}: agree {fmt(m.get('agreement_certain'))}; inside the "
                  f"certain predicted region {fmt(m.get('success_in_certain_region'))} (n={m['n_in_certain_region']})")
    if metrics.get("agreement") is not None:
        basis = ", ".join(f"{k} {v['agreement']:.1%} of {v['n']}" for k, v in metrics["agreement_by_basis"].items())
        print(f"  prediction and physics agree in {metrics['agreement']:.1%} of {metrics['n']} trials ({basis})")
        if metrics.get("n_predicted") not in (None, metrics["n"]) and metrics.get("agreement_predicted") is not None:
            print(f"  of the {metrics['n_predicted']} trials with a prediction: {metrics['agreement_predicted']:.1%}")
        if metrics.get("agreement_certain") is not None:
            print(f"  certain predictions (the perceived outline's error cannot change them): "
                  f"{metrics['n_certain']} of {metrics['n_predicted']} ({metrics['coverage_certain']:.1%}), "
                  f"agreement {metrics['agreement_certain']:.1%}")
    print(f"results: {res.results}\nsummary: {res.summary}")
    per_object = [f for f in res.figures if Path(f).parent.parent == out / "objects"]
    for f in res.figures:
        if f not in per_object:
            print(f"figure: {f}")
    if per_object:
        print(f"figures per object: {out / 'objects'}/ ({len(per_object)} figures; table: {out / 'objects.csv'})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
