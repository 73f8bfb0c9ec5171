"""Where the test suite compiles: XLA compile time per test, and the programs the persistent
compilation cache refused to store.

As a pytest plugin it records, in every test process (each xdist worker), for each test:
the seconds of `jax.monitoring`'s `backend_compile_duration` events (a compilation, or a load
from the persistent cache), the programs the persistent cache refused because they hold host
callbacks (`refused`: XLA cannot serialise them, so every run compiles them again) and those
it did not store because they compiled faster than `jax_persistent_cache_min_compile_time_secs`
(`fast`), both from JAX's "Not writing persistent cache entry" log records; it writes them to
`OUT/suite-compiles-<worker>.json` at the end:

    python -m pytest -q -p benchmarks.suite_compiles        # OUT: .pytest_cache/
    python -m benchmarks.suite_compiles [OUT]              # the summary table

`DIFFRAST_SUITE_COMPILES_DIR` sets `OUT`. Subprocesses that tests start are not counted.
"""

from __future__ import annotations

import collections
import json
import logging
import os
import pathlib
import sys

from .harness import COMPILE_EVENT, listen

ENV = "DIFFRAST_SUITE_COMPILES_DIR"
NOT_WRITTEN = "Not writing persistent cache entry"

_current = {"test": "(collection)"}
_records: dict = collections.defaultdict(lambda: {"compile_s": 0.0, "programs": 0,
                                                  "refused": 0, "fast": 0})


def _out_dir() -> pathlib.Path:
    return pathlib.Path(os.environ.get(ENV, ".pytest_cache"))


def _on_duration(event: str, duration: float, **kwargs) -> None:
    if event == COMPILE_EVENT:
        rec = _records[_current["test"]]
        rec["compile_s"] += duration
        rec["programs"] += 1


class _RefusedHandler(logging.Handler):
    def emit(self, record: logging.LogRecord) -> None:
        message = record.getMessage()
        if NOT_WRITTEN in message:
            rec = _records[_current["test"]]
            if "host callbacks" in message:
                rec["refused"] += 1
            elif "seconds to compile" in message:
                rec["fast"] += 1


def pytest_configure(config) -> None:
    listen(_on_duration)
    logger = logging.getLogger("jax._src.compiler")
    logger.addHandler(_RefusedHandler(level=logging.DEBUG))
    logger.setLevel(logging.DEBUG)  # JAX logs the refusal at DEBUG


def pytest_runtest_setup(item) -> None:
    _current["test"] = item.nodeid


def pytest_sessionfinish(session) -> None:
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    if worker == "main" and not _records:  # the xdist controller runs no test
        return
    out = _out_dir()
    out.mkdir(parents=True, exist_ok=True)
    (out / f"suite-compiles-{worker}.json").write_text(json.dumps(dict(_records), indent=1))


def summary(out: pathlib.Path, top: int = 15) -> str:
    """The merged records of `out` as text: totals, modules and tests by compile time."""
    records = {}
    for path in sorted(out.glob("suite-compiles-*.json")):
        records.update(json.loads(path.read_text()))
    if not records:
        raise FileNotFoundError(f"no suite-compiles-*.json in {out}: run the suite with "
                                f"`python -m pytest -p benchmarks.suite_compiles` first")
    keys = ("compile_s", "programs", "refused", "fast")
    by_module = collections.defaultdict(lambda: dict.fromkeys(keys, 0))
    for test, r in records.items():
        m = by_module[test.split("::")[0]]
        for k in keys:
            m[k] += r.get(k, 0)
    total = {k: sum(m[k] for m in by_module.values()) for k in keys}
    head = ["| compile s | programs | refused (callbacks) | not stored (fast) |",
            "|---|---|---|---|---|"]

    def row(name, r):
        return (f"| {name} | {r['compile_s']:.1f} | {r['programs']} | {r['refused']} | "
                f"{r.get('fast', 0)} |")

    lines = [f"{len(records)} tests compiled or loaded programs: {total['compile_s']:.1f} s "
             f"of XLA compile or cache load, {total['programs']} programs; "
             f"{total['refused']} refused by the persistent cache for host callbacks, "
             f"{total['fast']} not stored as faster to compile than the threshold", "",
             "| module " + head[0], head[1]]
    lines += [row(name, m) for name, m in
              sorted(by_module.items(), key=lambda kv: -kv[1]["compile_s"])[:top]]
    lines += ["", "| test " + head[0], head[1]]
    lines += [row(name, r)
              for name, r in sorted(records.items(), key=lambda kv: -kv[1]["compile_s"])[:top]]
    return "\n".join(lines)


if __name__ == "__main__":
    try:
        print(summary(pathlib.Path(sys.argv[1]) if len(sys.argv) > 1 else _out_dir()))
    except FileNotFoundError as exc:
        print(f"suite_compiles: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
