"""JAX's persistent compilation cache, on by default for the command line and the examples.

XLA compiles each program once per process; a fit's step takes seconds to compile, more than
the fit itself. `enable_compile_cache()` points JAX's persistent cache at a per-user folder so
that a program compiled once on this machine is loaded (in well under a second) by every later
process with the same JAX version, flags and device:

- folder: `$DIFFRAST_CACHE_DIR` if set, else the platform's user cache folder
  (`platformdirs.user_cache_dir("diffrast")`: `~/.cache/diffrast` on Linux,
  `~/Library/Caches/diffrast` on macOS, `%LOCALAPPDATA%\\diffrast\\Cache` on Windows) + `/jax`;
  a `JAX_COMPILATION_CACHE_DIR` the user set already wins;
- opt out: `DIFFRAST_NO_COMPILE_CACHE=1`, or `--no-compile-cache` on the command line;
- programs that compiled in at least `MIN_COMPILE_SECONDS` are stored, in at most `MAX_BYTES`
  (least recently used entries are evicted; the folder is locked while it is written, so
  concurrent processes can share it).

Only programs without host callbacks can be stored (XLA cannot serialise them): diffrast's
own compiled programs check traced values with NaN outputs instead (`diffrast.checks`). A
program of your own that calls `render` under `jax.jit` holds the default raising checks
(`eqx.error_if`, a callback) and is compiled again in every process, unless it is traced
with `DIFFRAST_TRACED_CHECKS=nan` or inside `with diffrast.traced_checks("nan"):`.
Library users opt in by calling `enable_compile_cache()` themselves; importing diffrast
changes no JAX setting.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import jax

__all__ = ["enable_compile_cache", "default_cache_dir", "MIN_COMPILE_SECONDS", "MAX_BYTES"]

MIN_COMPILE_SECONDS = 0.0
MAX_BYTES = 2 * 2**30
_OFF = ("1", "true", "yes", "on")


def default_cache_dir() -> Path:
    """`$DIFFRAST_CACHE_DIR`, else the platform's per-user cache folder for diffrast, + `/jax`."""
    import platformdirs

    env = os.environ.get("DIFFRAST_CACHE_DIR")
    return Path(env) if env else Path(platformdirs.user_cache_dir("diffrast")) / "jax"


def enable_compile_cache(path: str | os.PathLike | None = None, *,
                         min_compile_seconds: float = MIN_COMPILE_SECONDS,
                         max_bytes: int = MAX_BYTES) -> Path | None:
    """Turn on JAX's persistent compilation cache (see the module docstring).

    Call it before the first compilation of the process (JAX opens the cache then).

    **Arguments:**

    - `path`: the cache folder; default `default_cache_dir()`, or `JAX_COMPILATION_CACHE_DIR`
        when the user has set it.
    - `min_compile_seconds`: programs that compiled faster are not stored.
    - `max_bytes`: the cache's size limit (least recently used entries are evicted).

    **Returns:**

    The folder in use, or None when `DIFFRAST_NO_COMPILE_CACHE` is set or the folder cannot
    be created (a warning says why; compilation then simply is not cached).
    """
    if os.environ.get("DIFFRAST_NO_COMPILE_CACHE", "").strip().lower() in _OFF:
        return None
    if path is None:
        configured = jax.config.jax_compilation_cache_dir
        path = Path(configured) if configured else default_cache_dir()
    path = Path(path).expanduser()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        warnings.warn(f"diffrast: compilation cache disabled: cannot create {path} ({e})",
                      stacklevel=2)
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_seconds))
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    jax.config.update("jax_compilation_cache_max_size", int(max_bytes))
    return path
