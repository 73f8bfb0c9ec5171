"""Measurement primitives: compile time, timed runs, compiled memory, peak RSS, XLA compile
counts, and the log-log slope of a scaling series.

Protocol (benchmarks/README.md): `jax.jit(f).lower(...).compile()` wall time is the compile
time; then one warm-up call and `repeats` timed calls with `block_until_ready`, min and
median reported. Memory is XLA's own plan (`memory_analysis()`) and the process's peak RSS
above the RSS before the warm-up.
"""

from __future__ import annotations

import contextlib
import os
import resource
import statistics
import time

import jax
import numpy as np

COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"  # a compilation or a cache load
_COMPILES = [0]
_CALLBACKS: list = []
_LISTENING = [False]


def _on_event(event, duration, **kwargs):
    if event == COMPILE_EVENT:
        _COMPILES[0] += 1
    for callback in _CALLBACKS:
        callback(event, duration, **kwargs)


def listen(callback=None) -> None:
    """Register this module's one `jax.monitoring` duration listener (once per process) and,
    if given, `callback(event, duration, **kwargs)` to receive every duration event too."""
    if not _LISTENING[0]:
        jax.monitoring.register_event_duration_secs_listener(_on_event)
        _LISTENING[0] = True
    if callback is not None:
        _CALLBACKS.append(callback)


@contextlib.contextmanager
def jax_events():
    """Within the block, the list it yields collects `(event, fun_name, seconds)` of JAX's
    duration events (`jax.monitoring`: tracing, lowering, compilation, cache reads)."""
    records: list = []

    def record(event, duration, **kwargs):
        records.append((event, kwargs.get("fun_name", "?"), duration))

    listen(record)
    try:
        yield records
    finally:
        _CALLBACKS.remove(record)


def backend_compiles() -> int:
    """XLA backend compilations so far in this process (via jax.monitoring)."""
    listen()
    return _COMPILES[0]


def rss_bytes() -> int:
    """The process's current RSS (from /proc/self/statm; the all-time peak where absent)."""
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except OSError:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def _reset_peak_rss() -> bool:
    """Reset the kernel's RSS high-water mark (Linux ≥ 4.0); False where not permitted."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


class PeakRSS:
    """Peak RSS above the RSS at entry, from `resource.getrusage(RUSAGE_SELF).ru_maxrss`.

    With a reset high-water mark this is the peak of the block itself; otherwise (reset not
    permitted) it is only the growth of the process's all-time peak (`method` says which).
    After the block: `base` and `peak` in bytes, `delta = max(0, peak - base)`.
    """

    def __enter__(self):
        self.reset = _reset_peak_rss()
        self.base = rss_bytes() if self.reset else \
            resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
        return self

    def __exit__(self, *exc):
        self.peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
        self.delta = max(0, self.peak - self.base)
        self.method = "getrusage after clear_refs reset" if self.reset else \
            "getrusage high-water growth (reset not permitted)"


def memory_of(compiled) -> dict:
    try:
        ma = compiled.memory_analysis()
    except Exception as exc:  # noqa: BLE001
        return {"error": repr(exc)}
    if ma is None:
        return {"error": "memory_analysis() returned None"}
    d = {k: int(getattr(ma, f"{k}_size_in_bytes", 0) or 0)
         for k in ("temp", "argument", "output", "alias", "generated_code")}
    d["total_bytes"] = d["temp"] + d["argument"] + d["output"]
    return d


def compile_fn(fn, args) -> tuple:
    """`(compiled, times)`: `jit(fn)` lowered and compiled for `args`; wall seconds of both
    (`compile_s`), of lowering and of XLA's compile, and the CPU seconds of XLA's compile
    (every thread of the process)."""
    t0 = time.perf_counter()
    lowered = jax.jit(fn).lower(*args)
    t1, c1 = time.perf_counter(), time.process_time()
    compiled = lowered.compile()
    t2, c2 = time.perf_counter(), time.process_time()
    return compiled, {"compile_s": t2 - t0, "lower_s": t1 - t0, "xla_compile_s": t2 - t1,
                      "xla_compile_cpu_s": c2 - c1}


def time_compiled(compiled, args, repeats: int) -> tuple[dict, object]:
    """Warm-up, then `repeats` timed calls (≥ 3 unless `repeats` < 3 was asked for)."""
    with PeakRSS() as rss:
        t0 = time.perf_counter()
        out = jax.block_until_ready(compiled(*args))
        warm = time.perf_counter() - t0
        n = repeats if warm < 5.0 else min(repeats, 3)  # protocol minimum for slow cases
        times = []
        for _ in range(n):
            t0 = time.perf_counter()
            jax.block_until_ready(compiled(*args))
            times.append(time.perf_counter() - t0)
    return {"warmup_s": warm, "times_s": times, "min_s": min(times),
            "median_s": statistics.median(times), "repeats": n,
            "rss_peak_delta_bytes": int(rss.delta), "rss_method": rss.method}, out


def loglog_slope(xs, ys):
    xs, ys = np.asarray(xs, float), np.asarray(ys, float)
    ok = (xs > 0) & (ys > 0)
    if ok.sum() < 2:
        return None
    return float(np.polyfit(np.log(xs[ok]), np.log(ys[ok]), 1)[0])
