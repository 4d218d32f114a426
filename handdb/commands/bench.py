"""``handdb bench``: fit recognizers on one database, predict another, write a report folder."""

from __future__ import annotations

import argparse

import numpy as np

from dbtools.errors import UserError


def register(sub) -> None:
    p = sub.add_parser("bench", help="benchmark recognizers: fit on --train, predict --test, report",
                       description="Fit each --method on the --train database, predict every sample "
                       "of --test, and write results.json, report.md and plots into --out.")
    p.add_argument("--train", required=True, help="database folder the methods are fitted on")
    p.add_argument("--test", required=True, help="database folder of the queries")
    p.add_argument("--method", required=True,
                   help="method name(s), comma separated (see --list-methods)")
    p.add_argument("--task", choices=("classify", "regress"), required=True)
    p.add_argument("--out", required=True, help="report folder (created)")
    p.add_argument("--train-split", help="use only train samples of this split")
    p.add_argument("--test-split", help="use only test samples of this split")
    p.add_argument("--holdout", type=float, metavar="F",
                   help="with --train == --test: per label, the last fraction F of the frames "
                   "(contiguous, by sequence and frame number) are the queries, the rest the database")
    p.add_argument("--limit", type=int, help="use at most this many queries (evenly spaced)")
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
        tr.extend(rows[:len(rows) - n_test])
        te.extend(rows[len(rows) - n_test:])
    return db.take(sorted(tr)), db.take(sorted(te))


def run(args: argparse.Namespace) -> int:
    from dbtools.database import Database
    from recognizers.base import method_names
    from recognizers.harness import run_benchmark

    names = [m.strip() for m in args.method.split(",") if m.strip()]
    known = method_names()
    bad = [m for m in names if m not in known]
    if bad:
        raise UserError(f"--method: unknown {', '.join(bad)}; known: {', '.join(known)}")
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
    if args.limit and args.limit < len(test):
        test = test.take(np.linspace(0, len(test) - 1, args.limit).round().astype(int))
    print(f"bench: {len(train)} database samples, {len(test)} queries, task {args.task}")
    run_benchmark(train, test, names, args.task, args.out)
    print(f"bench: wrote {args.out}/results.json and report.md")
    return 0
