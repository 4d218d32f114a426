"""Per-module mutation scores from mutmut's result files (``make mutation`` prints them).

mutmut keeps one ``mutants/<file>.meta`` per mutated file with the exit code of every mutant;
its own score is killed (+ timeout) over all mutants that were not skipped (a mutant
not yet checked counts as not killed).  Modules are the
four of docs/mutation.md: ``sync/`` (all its files together), ``dbtools/sampling.py``,
``recognizers/sig/emd.py`` and ``glove/protocol.py``.

    python tests/_mutation_scores.py [--files]
    python tests/_mutation_scores.py --sample sync 600     # names of 600 random sync mutants
    python tests/_mutation_scores.py --sample sync 250 1   # another draw (seed 1)

``--sample MODULE N [SEED]`` prints N mutant names of a module's files drawn at random (seed 0) from
the generated mutants, for ``make mutation MUTANTS="$(...)"`` when the whole module takes longer
than there is time for; the scores of the drawn mutants then estimate the module's score (the
95 % interval printed with ``--sample-score MODULE N [SEED]``).

``--exclude GLOB ...`` (after the other arguments) leaves the mutants matching any of the globs
out of the draw: a stratum run whole (e.g. the functions changed since the last run) is then
scored on its own and the sample estimates the rest.  Draws of N and of a larger N with the same
seed agree on their first N names (up to about 1,300 of 5,000), so a sample can be run in rounds
of growing N.

    python tests/_mutation_scores.py --sample sync 200 3 --exclude 'sync.refine.x_refine_clock__*'
"""

from __future__ import annotations

import json
import sys
from collections import Counter
from pathlib import Path

from mutmut.stats import status_by_exit_code

MODULES = {
    "sync/": lambda p: p.startswith("sync/"),
    "dbtools/sampling.py": lambda p: p == "dbtools/sampling.py",
    "recognizers/sig/emd.py": lambda p: p == "recognizers/sig/emd.py",
    "glove/protocol.py": lambda p: p == "glove/protocol.py",
}


def _read(meta: Path) -> dict:
    """A .meta file's exit codes (mutmut may be rewriting it: read again until it parses)."""
    import time

    for _ in range(50):
        try:
            return json.loads(meta.read_text()).get("exit_code_by_key", {})
        except json.JSONDecodeError:
            time.sleep(0.1)
    raise RuntimeError(f"{meta}: not valid JSON")


def _counts(root: Path) -> dict[str, Counter]:
    out: dict[str, Counter] = {}
    for meta in sorted(root.rglob("*.py.meta")):
        rel = meta.relative_to(root).as_posix()[: -len(".meta")]
        codes = _read(meta)
        c = Counter(status_by_exit_code[code] for code in codes.values())
        c["total"] = len(codes)
        out[rel] = c
    return out


def _line(name: str, c: Counter) -> str:
    # mutmut's own score: (killed + timeout) / (all - skipped)
    tested = c["total"] - c["skipped"]
    killed = c["killed"] + c["timeout"]
    score = 100.0 * killed / tested if tested else float("nan")
    return (
        f"{name:28s} {c['total']:6d} {killed:7d} {c['survived']:8d} {c['no tests']:8d} "
        f"{c['not checked']:8d} {score:6.1f} %"
    )


def _mutant_names(root: Path, module: str, exclude: list[str] = ()) -> list[str]:
    from fnmatch import fnmatchcase

    match = MODULES[module if module.endswith((".py", "/")) else module + "/"]
    names = []
    for meta in sorted(root.rglob("*.py.meta")):
        rel = meta.relative_to(root).as_posix()[: -len(".meta")]
        if match(rel):
            names += sorted(_read(meta))
    return [m for m in names if not any(fnmatchcase(m, g) for g in exclude)]


def _sample(root: Path, module: str, n: int, seed: int = 0, exclude: list[str] = ()) -> list[str]:
    import random

    names = _mutant_names(root, module, exclude)
    return sorted(random.Random(seed).sample(names, min(n, len(names))))


def _sample_score(root: Path, module: str, n: int, seed: int = 0, exclude: list[str] = ()) -> None:
    codes = {}
    for meta in root.rglob("*.py.meta"):
        codes.update(_read(meta))
    drawn = _sample(root, module, n, seed, exclude)
    st = Counter(status_by_exit_code[codes[m]] for m in drawn)
    done = sum(st.values()) - st["not checked"] - st["skipped"]
    k = st["killed"] + st["timeout"]
    p = k / done if done else float("nan")
    half = 1.96 * (p * (1 - p) / done) ** 0.5 if done else float("nan")
    print(f"{module}: {k} of {done} sampled mutants killed: {100 * p:.1f} % +- {100 * half:.1f} %")
    print("  " + ", ".join(f"{name} {c}" for name, c in sorted(st.items())))


def main(argv: list[str]) -> int:
    root = Path("mutants")
    if not root.is_dir():
        print("no mutants/ folder: run `make mutation` first", file=sys.stderr)
        return 1
    exclude: list[str] = []
    if "--exclude" in argv:
        at = argv.index("--exclude")
        argv, exclude = argv[:at], argv[at + 1 :]
    seed = int(argv[3]) if len(argv) > 3 else 0
    if argv[:1] == ["--sample"]:
        print(" ".join(_sample(root, argv[1], int(argv[2]), seed, exclude)))
        return 0
    if argv[:1] == ["--sample-score"]:
        _sample_score(root, argv[1], int(argv[2]), seed, exclude)
        return 0
    per_file = _counts(root)
    head = f"{'module':28s} {'total':>6s} {'killed':>7s} {'survived':>8s} {'no tests':>8s} {'unrun':>8s}  score"
    print(head)
    for name, match in MODULES.items():
        c = sum((v for k, v in per_file.items() if match(k)), Counter())
        print(_line(name, c))
    if "--files" in argv:
        print()
        for k, v in per_file.items():
            if v["total"]:
                print(_line(k, v))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
