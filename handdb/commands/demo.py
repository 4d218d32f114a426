"""``handdb demo``: the whole flow that exists so far, on the simulated rig."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run the whole flow on the simulated rig and print what it did")
    p.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    p.add_argument("--seconds", type=float, default=8.0, help="length of the simulated sequence (s)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from handdb.demo import run_demo

    return run_demo(args.out, seconds=args.seconds, seed=args.seed)
