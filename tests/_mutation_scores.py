"""Per-module mutation scores from mutmut's result files (``make mutation`` prints them).

mutmut keeps one ``mutants/<file>.meta`` per mutated file with the exit code of every mutant;
its own score is killed (+ timeout) over all mutants that were not skipped (a mutant
not yet checked counts as not killed).  Modules are the
four of docs/mutation.md: ``sync/`` (all its files together), ``dbtools/sampling.py``,
``recognizers/sig/emd.py`` and ``glove/protocol.py``.

    python tests/_mutation_scores.py [--files]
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


def _counts(root: Path) -> dict[str, Counter]:
    out: dict[str, Counter] = {}
    for meta in sorted(root.rglob("*.py.meta")):
        rel = meta.relative_to(root).as_posix()[: -len(".meta")]
        codes = json.loads(meta.read_text()).get("exit_code_by_key", {})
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


def main(argv: list[str]) -> int:
    root = Path("mutants")
    if not root.is_dir():
        print("no mutants/ folder: run `make mutation` first", file=sys.stderr)
        return 1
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
