#!/usr/bin/env python3
"""Compare two experiment results files (results.jsonl) trial by trial, by trial id: every field except the
timing (wall clock, per-phase seconds, worker pid). Used for refactors that must not change answers:

    python scripts/compare_experiments.py before/results.jsonl after/results.jsonl

Prints one line per differing or missing trial and a count; exit status 0 when every trial is identical,
1 otherwise.
"""
from __future__ import annotations

import json
import sys

#: record fields that legitimately differ between runs
SKIP = frozenset({"timing"})


def load(path: str) -> dict[str, dict]:
    with open(path) as f:
        return {r["id"]: r for r in (json.loads(line) for line in f if line.strip())}


def differences(a, b, path: str = ""):
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if path == "" and k in SKIP:
                continue
            if k not in a or k not in b:
                yield f"{path}.{k}: only in {'the second' if k in b else 'the first'}"
            else:
                yield from differences(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b)):
            yield from differences(x, y, f"{path}[{i}]")
    elif a != b:
        yield f"{path}: {a!r} != {b!r}"


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2:
        sys.stderr.write("usage: compare_experiments.py FIRST/results.jsonl SECOND/results.jsonl\n")
        return 2
    a, b = load(args[0]), load(args[1])
    print(f"{len(a)} and {len(b)} records, {len(set(a) & set(b))} trial ids in common")
    bad = 0
    for tid in sorted(set(a) | set(b)):
        if tid not in a or tid not in b:
            print(f"{tid}: missing in the {'first' if tid not in a else 'second'} file")
            bad += 1
            continue
        d = list(differences(a[tid], b[tid]))
        if d:
            bad += 1
            print(f"{tid}: {len(d)} differing field(s), e.g. {'; '.join(d[:3])}")
    print(f"{bad} trial(s) differ")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
