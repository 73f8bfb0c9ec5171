"""diffrast's benchmark suite: `python -m benchmarks.run --help` (see benchmarks/README.md).

Modules: `run` (the CLI), `scenes` (the benchmark scene and the timed functions), `harness`
(compile/time/memory primitives), `cases` (one case: naming, measuring, the sweeps),
`gl_side` + `llvmpipe` (Mesa llvmpipe side by side), `targets`, `fits`, `profiling` (stages,
XLA ops, recompiles), `machine` (commit, machine, versions), `report` (RESULTS.md).
"""

import os

# Before any submodule imports jax: take GPU memory as needed, not all at once.
os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
