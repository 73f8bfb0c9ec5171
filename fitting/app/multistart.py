"""The multi-start flags of `diffrast fit`: `--starts`, `--keep`, `--start-scale`,
`--start-steps`, `--keep-first`, `--rotation-starts` (see `fitting.app.cli`), their checks
against each other, and `fitting.fit`'s `start_steps` / `start_scale` / `keep` from them
(ints, or tuples for several rounds: `fitting.rounds`).
"""

from __future__ import annotations

import argparse

from diffrast.cli import UsageError, int_at_least


def add_multistart_arguments(p: argparse.ArgumentParser) -> None:
    """The multi-start flags (parsed lists are tuples of ints >= 1)."""
    p.add_argument("--starts", type=int_at_least(1), default=1, metavar="K",
                   help="multi-start: K initial guesses, run together (1)")
    p.add_argument("--keep", type=_per_round, default=(1,), metavar="K2[,K2...]",
                   help="multi-start: carry the K2 best starts through the whole fit (1); "
                        "a list: how many each round keeps")
    p.add_argument("--start-scale", type=_per_round, default=(1,), metavar="F[,F...]",
                   help="multi-start: the starts' first steps on images F times smaller (1); "
                        "a list: each round's")
    p.add_argument("--start-steps", type=_per_round, default=None, metavar="N[,N...]",
                   help="multi-start: the starts' first steps (10); a list: each round's")
    p.add_argument("--keep-first", action="store_true",
                   help="multi-start: carry the scene file's own start through as well")
    p.add_argument("--rotation-starts", action="store_true",
                   help="multi-start: the K starts rotate the free pose evenly over SO(3) "
                        "(instead of random perturbations)")


def _per_round(text: str) -> tuple[int, ...]:
    """argparse `type=`: `N` or `N,N,...` (one per multi-start round), integers >= 1."""
    parse = int_at_least(1)
    return tuple(parse(part.strip()) for part in text.split(","))


def _shown(values: tuple[int, ...]) -> str:
    return ",".join(map(str, values))


def check_multistart(args) -> None:
    """The multi-start flags against each other and `--starts` (UsageError, before anything
    is loaded)."""
    given = {"--start-steps": args.start_steps or (10,), "--start-scale": args.start_scale,
             "--keep": args.keep}
    lists = {flag: len(v) for flag, v in given.items() if len(v) > 1}
    if len(set(lists.values())) > 1:
        raise UsageError("--start-steps, --start-scale and --keep give one value per "
                         "multi-start round, as many each: got "
                         + ", ".join(f"{n} for {flag}" for flag, n in lists.items()))
    if args.keep[0] > args.starts:
        need = "as many" if len(args.keep) == 1 else str(args.keep[0])
        raise UsageError(f"--keep {_shown(args.keep)} needs at least {need} --starts (got "
                         f"{args.starts})")
    if any(b > a for a, b in zip(args.keep, args.keep[1:])):
        raise UsageError(f"--keep {_shown(args.keep)}: each round keeps at most as many "
                         f"starts as the one before")
    if args.start_steps is not None and args.starts == 1:
        raise UsageError(f"--start-steps {_shown(args.start_steps)} sets the first steps of "
                         f"a multi-start: it needs --starts K (K > 1)")
    if max(args.start_scale) > 1 and args.starts == 1:
        raise UsageError(f"--start-scale {_shown(args.start_scale)} scales the first steps "
                         f"of a multi-start: it needs --starts K (K > 1)")
    if args.keep_first and args.starts == 1:
        raise UsageError("--keep-first keeps the first start of a multi-start: it needs "
                         "--starts K (K > 1)")
    if args.rotation_starts and args.starts == 1:
        raise UsageError("--rotation-starts spreads the starts of a multi-start: it needs "
                         "--starts K (K > 1)")


def round_options(args) -> dict:
    """`fit`'s `start_steps`, `start_scale`, `keep`: ints, or tuples for several rounds."""
    out = {"start_scale": args.start_scale, "keep": args.keep}
    if args.start_steps is not None:
        out["start_steps"] = args.start_steps
    return {k: v[0] if len(v) == 1 else v for k, v in out.items()}
