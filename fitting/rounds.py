"""Multi-start rounds (successive halving): which starts run how many steps on which grid.

`fitting.fit(starts=..., start_steps=..., start_scale=..., keep=...)`: each of the three an
int (the same for every round) or a tuple (one entry per round). Round `r` runs the survivors
of round `r − 1` (every start in the first) for `steps` steps on a pixel grid `scale` times
coarser and keeps the `keep` best; `plan_rounds` validates the arguments (errors name them)
and returns the rounds; `fitting.fitter.fit_objective` runs them.
"""

from __future__ import annotations

from typing import NamedTuple


class Round(NamedTuple):
    """One multi-start round: every survivor of the round before runs `steps` steps on a
    grid `scale` times coarser, and the `keep` best go on."""

    steps: int
    scale: int
    keep: int


def plan_rounds(start_steps, start_scale, keep, count: int | None) -> list[Round]:
    """The validated rounds of `fit(start_steps=, start_scale=, keep=)` for `count` starts
    (None: no multi-start): each an int (every round) or a tuple (one entry per round)."""
    given = {"start_steps": start_steps, "start_scale": start_scale, "keep": keep}
    lengths = {name: len(v) for name, v in given.items() if isinstance(v, (tuple, list))}
    if len(set(lengths.values())) > 1:
        raise ValueError("fit(start_steps=, start_scale=, keep=): tuples give one entry per "
                         "multi-start round and must have the same length; got "
                         + ", ".join(f"{name} {n}" for name, n in lengths.items()))
    n = next(iter(lengths.values()), 1)
    per = {}
    for name, value in given.items():
        values = list(value) if name in lengths else [value]
        if not values or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 1
                                 for v in values):
            raise ValueError(f"fit({name}=...) must be a positive int (or a non-empty tuple "
                             f"of them, one per multi-start round); got {value!r}")
        per[name] = values * n if name not in lengths else values
    rounds = [Round(*r) for r in zip(per["start_steps"], per["start_scale"], per["keep"])]
    if count is None:
        if max(per["keep"]) > 1:
            raise ValueError(f"fit(keep={keep!r}) needs at least {max(per['keep'])} starts; "
                             f"got none (fit(starts=...))")
        if max(per["start_scale"]) > 1:
            raise ValueError(f"fit(start_scale={start_scale!r}) scales a multi-start's first "
                             f"steps: it needs starts (fit(starts=...))")
        if n > 1:
            raise ValueError(f"fit(start_steps={start_steps!r}) gives {n} multi-start rounds: "
                             f"they need starts (fit(starts=...))")
        return rounds
    before = count
    for k, r in enumerate(rounds):
        if r.keep > before:
            if k == 0:
                raise ValueError(f"fit(keep={keep!r}) needs at least {r.keep} starts; got "
                                 f"{count} (fit(starts=...))")
            raise ValueError(f"fit(keep={keep!r}): round {k + 1} would keep {r.keep} of the "
                             f"{before} starts round {k} kept; each round keeps at most as "
                             f"many as the one before")
        before = r.keep
    return rounds
