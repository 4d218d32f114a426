"""``handdb bench``: fit recognizers on one database, predict another, write a report folder."""

from __future__ import annotations

import argparse

import numpy as np

from dbtools.errors import UserError


def register(sub) -> None:
    p = sub.add_parser(
        "bench",
        help="benchmark recognizers: fit on --train, predict --test, report",
        description="Fit each --method on the --train database, predict every sample "
        "of --test, and write results.json, report.md and plots into --out.",
    )
    p.add_argument("--list-methods", action="store_true", help="print the method names and stop")
    p.add_argument("--train", help="database folder the methods are fitted on (required)")
    p.add_argument("--test", help="database folder of the queries (required)")
    p.add_argument(
        "--method",
        metavar="NAME[:KEY=VALUE...],...",
        action="append",
        help="method name(s), comma separated or the option repeated (see --list-methods; "
        "required); options "
        "follow a name after ':', e.g. src:segment=nearest:lam=0.005 (results.json records them)",
    )
    p.add_argument("--task", choices=("classify", "regress"), help="(required)")
    p.add_argument("--out", help="report folder, created (required)")
    p.add_argument("--train-split", help="use only train samples of this split")
    p.add_argument("--test-split", help="use only test samples of this split")
    p.add_argument(
        "--holdout",
        type=float,
        metavar="F",
        help="with --train == --test: per label, the last fraction F of the frames "
        "(contiguous, by sequence and frame number) are the queries, the rest the database",
    )
    p.add_argument(
        "--cv",
        metavar="group[:COLUMN]",
        help="leave one group out on the --train database alone: one fold per value of "
        "COLUMN (default sequence, e.g. the subject; a sample-table column or extra key); "
        "per-fold and mean ± std scores, per-group table, confusion over all folds",
    )
    p.add_argument("--limit", type=int, help="use at most this many queries (evenly spaced)")
    p.add_argument(
        "--with-color",
        action="store_true",
        help="use only samples that have a colour frame (so that every method sees the "
        "same queries when some need colour)",
    )
    p.add_argument(
        "--perturb",
        metavar="SPEC",
        help="robustness suite: rotate:A-B,scale:A-B,noise:SIGMA_MM,occlude:FRACTION "
        "(each level scored on the perturbed test frames)",
    )
    p.add_argument("--workers", type=int, help="local worker processes for the queries (default 1)")
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run the queries on a Dask cluster (tcp://host:8786, or local:N)",
    )
    p.set_defaults(func=run)


def contiguous_holdout(db, fraction: float):
    """(train view, test view): per label, the last ``fraction`` of frames in recording order."""
    t = db.table
    if not 0 < fraction < 1:
        raise UserError(f"--holdout must be between 0 and 1, got {fraction}")
    labels = t["label"].fillna("").to_numpy()
    order_cols = [c for c in ("sequence", "frame", "id") if c in t.columns]
    tr, te = [], []
    for lab in sorted(set(labels)):
        rows = t[labels == lab].sort_values(order_cols, kind="stable").index.to_numpy()
        n_test = int(round(fraction * len(rows)))
        tr.extend(rows[: len(rows) - n_test])
        te.extend(rows[len(rows) - n_test :])
    return db.take(sorted(tr)), db.take(sorted(te))


def _check_options(args: argparse.Namespace, names: list[str]) -> None:
    """Numbers in range, a usable --out: checked before any database is read."""
    from pathlib import Path

    from dbtools import validate as V

    if not names:
        raise UserError(f"--method: no method named in {','.join(args.method)!r}")
    V.number("--limit", args.limit, lo=1, integer=True, optional=True)
    V.number("--workers", args.workers, lo=1, hi=1024, integer=True, optional=True)
    V.number("--holdout", args.holdout, lo=0, hi=1, lo_open=True, hi_open=True, optional=True)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: exists and is not a folder")
    if (out / "manifest.json").exists() or (out / "poses.parquet").exists():
        raise UserError(f"--out {out}: is a database or session folder; choose a report folder")
    for db in (args.train, args.test):
        if db and Path(db).resolve() in (out.resolve(), *out.resolve().parents):
            raise UserError(f"--out {out}: is inside the database {db}; choose another folder")
    V.writable_place("--out", out)
    if args.perturb:
        from recognizers.perturb import parse_perturb

        parse_perturb(args.perturb)


def _list_methods(known: list[str]) -> None:
    """One method per line; a plug-in's line names its package, a broken plug-in why."""
    from recognizers.base import plugin_errors, plugin_origins

    origins = plugin_origins()
    for n in known:
        print(f"{n}  (plug-in: {origins[n]})" if n in origins else n)
    for n, why in plugin_errors().items():
        print(f"# plug-in {n!r} not loaded: {why}")


def _check_method_specs(names: list[str], known: list[str]) -> None:
    """Each ``name[:key=value...]`` names a known method with options it accepts."""
    from recognizers.base import make_method, parse_method_spec

    for spec in names:
        try:
            base, _ = parse_method_spec(spec)
            if base not in known:
                raise ValueError(f"unknown {base}; known: {', '.join(known)}")
            make_method(spec)
        except ValueError as e:
            raise UserError(f"--method {spec}: {e}") from None
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise UserError(f"--method: {dup[0]} given twice")


def _check_results(results: dict, names: list[str]) -> None:
    """Exit non-zero when no method produced a single answer."""
    why = {}
    for n in names:
        r = results.get(n, {}) if isinstance(results, dict) else {}
        errors = r.get("errors", {}).get("count", 0)
        if r.get("fit_error") or (r.get("n_queries") is not None and errors >= r["n_queries"]):
            why[n] = r.get("fit_error") or f"all {r['n_queries']} queries failed"
    if names and len(why) == len(names):
        raise UserError(
            "every method failed: " + "; ".join(f"{n}: {w}" for n, w in why.items()), exit_code=1
        )


def run(args: argparse.Namespace) -> int:
    from dbtools.database import Database
    from recognizers.base import method_names
    from recognizers.harness import run_benchmark

    known = method_names()
    if args.list_methods:
        _list_methods(known)
        return 0
    cv_column = _cv_column(args.cv) if args.cv else None
    need = (
        ("train", "method", "task", "out")
        if cv_column
        else ("train", "test", "method", "task", "out")
    )
    missing = [f"--{k}" for k in need if not getattr(args, k)]
    if missing:
        raise UserError(f"missing {', '.join(missing)} (see handdb bench --help)")
    names = [m.strip() for spec in args.method for m in spec.split(",") if m.strip()]
    _check_options(args, names)
    _check_method_specs(names, known)
    if cv_column:
        return _run_cv(args, names, cv_column)
    train = Database.open(args.train)
    test = train if args.test == args.train else Database.open(args.test)
    if args.holdout is not None:
        if args.test != args.train:
            raise UserError("--holdout needs --train and --test to be the same database")
        train, test = contiguous_holdout(train, args.holdout)
    if args.train_split:
        train = train.filter(split=args.train_split)
    if args.test_split:
        test = test.filter(split=args.test_split)
    if not len(train):
        raise UserError(f"{args.train}: no training samples (split {args.train_split!r})")
    if not len(test):
        raise UserError(f"{args.test}: no test samples (split {args.test_split!r})")
    if args.with_color:
        train, test = train.filter(has_color=True), test.filter(has_color=True)
        if not len(train) or not len(test):
            raise UserError(
                "--with-color: no samples with a colour frame in the train or test database"
            )
    if args.limit and args.limit < len(test):
        test = test.take(np.linspace(0, len(test) - 1, args.limit).round().astype(int))
    perturbations = None
    if args.perturb:
        from recognizers.perturb import parse_perturb

        perturbations = parse_perturb(args.perturb)
    print(f"bench: {len(train)} database samples, {len(test)} queries, task {args.task}")
    from dbtools.executor import make_executor
    from recognizers.harness import parallel_executor

    with make_executor(args.workers or 1, args.scheduler) as ex:
        results = run_benchmark(
            train,
            test,
            names,
            args.task,
            args.out,
            executor=parallel_executor(ex),
            perturbations=perturbations,
        )
    _check_results(results, names)
    print(f"bench: wrote {args.out}/results.json and report.md")
    return 0


def _cv_column(spec: str) -> str:
    kind, _, col = spec.partition(":")
    if kind != "group" or (_ and not col.strip()):
        raise UserError(f"--cv: {spec!r} is not group or group:COLUMN")
    return col.strip() or "sequence"


def _run_cv(args: argparse.Namespace, names: list[str], column: str) -> int:
    """``--cv group[:COLUMN]``: leave one group out on the --train database."""
    from dbtools.database import Database
    from dbtools.executor import make_executor
    from recognizers.crossval import run_group_cv
    from recognizers.harness import parallel_executor

    if args.test and args.test != args.train:
        raise UserError("--cv folds one database: give --train only (or --test equal to it)")
    bad = [f for f in ("holdout", "train_split", "test_split", "limit") if getattr(args, f)]
    if bad:
        raise UserError(f"--cv cannot be combined with --{bad[0].replace('_', '-')}")
    db = Database.open(args.train)
    if args.with_color:
        db = db.filter(has_color=True)
        if not len(db):
            raise UserError(f"--with-color: no samples with a colour frame in {args.train}")
    perturbations = None
    if args.perturb:
        from recognizers.perturb import parse_perturb

        perturbations = parse_perturb(args.perturb)
    print(f"bench: leave one {column} out on {len(db)} samples, task {args.task}")
    with make_executor(args.workers or 1, args.scheduler) as ex:
        run_group_cv(
            db,
            names,
            args.task,
            args.out,
            column=column,
            executor=parallel_executor(ex),
            perturbations=perturbations,
        )
    print(f"bench: wrote {args.out}/results.json and report.md (folds in {args.out}/fold_*)")
    return 0
