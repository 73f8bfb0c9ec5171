"""Test configuration: float64 everywhere (gradient checks against finite differences need it).

Tests that check float32 behaviour build float32 arrays explicitly.

Compiled programs are shared through JAX's persistent compilation cache in
`.pytest_cache/diffrast-jax` (both xdist workers and every `diffrast`/example subprocess use
it, and a second run of the suite loads instead of compiling; `DIFFRAST_NO_COMPILE_CACHE=1`
turns it off).

Compile time: on XLA:CPU the suite is almost all compilation, and most of a compile is
LLVM optimising and emitting the fused kernels. So, unless the environment already says
otherwise, the tests compile with XLA's classic fusion emitters
(`--xla_cpu_use_fusion_emitters=false` in `XLA_FLAGS`) and without LLVM's optimisations
(`JAX_DISABLE_MOST_OPTIMIZATIONS=1`: `xla_backend_optimization_level` 0); every subprocess
inherits both. Measured on this 2-core machine (`python -m benchmarks.compile_cost`,
benchmarks/analysis.md): the classic emitters take 35–48 % less compile CPU time per render
program, and level 0 takes 2.7–3.0× less again (1.8 s CPU instead of 4.9–5.5 s for a
render's gradient, 16²–64²), while the programs run 1.8–3.5× slower. The whole suite from an
empty cache: 10 min 40 s → 7 min 48 s; with a warm cache 3 min 50 s → 4 min 15 s; paired an
hour later on a slower machine, 13 min 55 s → 8 min 7 s and 5 min 4 s → 5 min 25 s (analysis,
"eighth look"). Tests that run their programs long enough for the optimised code to pay for
its compile (real-photo fits, long sweeps) are marked `optimized`: they and their
subprocesses compile with LLVM's optimisations (`optimized_programs`). The library itself
leaves both settings alone; nothing checked depends on them (the values differ in rounding
only, which no test may depend on).

The fast subset (`python -m pytest -q -m "not slow"`, README): the modules in `FAST_MODULES`,
unit tests of the transforms, cameras, meshes, clipping, rotations, scene files, the bad-input
table, Lie groups, losses and the scene graph, which compile small programs only. Every test
of the other modules (renders, fits, examples, benchmarks, subprocess checks: nearly all of
the suite's compile time) is marked `slow` here, as are the `@pytest.mark.slow` tests inside
the fast modules. Measured cold on this 2-core machine (2026-12-22): these 15 modules'
441 fast tests take 172 s on one worker, about 90 s with the default two. CI runs everything.

Run-time checks: the tests' own jitted programs around `render` are traced with
`DIFFRAST_TRACED_CHECKS=nan` (unless the environment sets it; every subprocess inherits it), so
the persistent cache can store them too: in the default mode, `"raise"`, each holds an
`eqx.error_if` host callback, which XLA cannot serialise, so every run of the suite compiled
them again (39 in-process programs at ebe7760, the largest gradient checks of test_render and
test_parts among them, and the sharding subprocess checks'). A failed check then
makes the outputs NaN, which fails any comparison; the tests of the exceptions themselves run
with the `raising_checks` fixture (the library's default). `DIFFRAST_TRACED_CHECKS=raise`
runs every test in the library's default mode, as the suite did before.

Memory maps: XLA:CPU maps a few memory regions per compiled program and Linux allows a process
`vm.max_map_count` (65,530 by default) of them; a test worker that has compiled thousands of
programs runs out, and XLA's next compilation segfaults (`backend_compile_and_load`; seen in
`test_render.py` and `test_fuzz_finite.py` under `-n 1`). After each test, when the worker
holds more than `MAX_MAPS` maps, `jax.clear_caches()` frees the compiled programs (those still
needed are reloaded from the persistent cache).
"""

import os
import pathlib

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
os.environ.setdefault("DIFFRAST_TRACED_CHECKS", "nan")  # see the module docstring
FAST_COMPILE_FLAG = "--xla_cpu_use_fusion_emitters=false"
if "xla_cpu_use_fusion_emitters" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + FAST_COMPILE_FLAG).strip()
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")  # read when jax is imported

import jax  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_enable_x64", True)

REPO = pathlib.Path(__file__).resolve().parents[1]
CACHE = pathlib.Path(os.environ.get("DIFFRAST_TEST_CACHE_DIR",
                                    REPO / ".pytest_cache" / "diffrast-jax"))
MAX_MAPS = 30_000

if os.environ.get("DIFFRAST_NO_COMPILE_CACHE", "").strip().lower() not in ("1", "true", "yes",
                                                                           "on"):
    # What diffrast.enable_compile_cache does (diffrast itself must not be imported before
    # the jaxtyping import hook is installed, after this file is loaded).
    os.environ["DIFFRAST_CACHE_DIR"] = str(CACHE)  # the subprocesses' cache too
    CACHE.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(CACHE))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    jax.config.update("jax_compilation_cache_max_size", 4 * 2**30)


def _num_maps() -> int:
    try:
        with open("/proc/self/maps", "rb") as f:
            return sum(1 for _ in f)
    except OSError:  # not Linux
        return 0


@pytest.hookimpl(trylast=True)
def pytest_runtest_teardown(item, nextitem):
    if _num_maps() > MAX_MAPS:
        import gc

        jax.clear_caches()
        gc.collect()


FAST_MODULES = frozenset({
    "test_bad_input.py", "test_camera.py", "test_clip.py", "test_io.py", "test_mesh.py",
    "test_matrix_stack.py", "test_primitives.py", "test_rotations.py", "test_scene_file.py",
    "test_scene_file_errors.py", "test_transforms.py", "test_fitting_lie.py",
    "test_fitting_losses.py", "test_scene_graph.py", "test_layers.py", "test_fitting_starts.py",
})


def pytest_collection_modifyitems(config, items):
    """Mark `slow` every test outside `FAST_MODULES` (see the module docstring)."""
    slow = pytest.mark.slow
    for item in items:
        if item.path.name not in FAST_MODULES:
            item.add_marker(slow)


@pytest.fixture(autouse=True)
def optimized_programs(request, monkeypatch):
    """For a test marked `optimized`: its programs, and its subprocesses', are compiled with
    LLVM's optimisations (the suite's default turns them off, module docstring)."""
    if request.node.get_closest_marker("optimized") is None:
        yield
        return
    monkeypatch.setenv("JAX_DISABLE_MOST_OPTIMIZATIONS", "0")
    before = jax.config.values["jax_disable_most_optimizations"]
    jax.config.update("jax_disable_most_optimizations", False)
    try:
        yield
    finally:
        jax.config.update("jax_disable_most_optimizations", before)  # env: monkeypatch


@pytest.fixture
def raising_checks(monkeypatch):
    """Checks on traced values raise (`eqx.error_if`), the library's default, in this test and
    its subprocesses (the suite's default is `DIFFRAST_TRACED_CHECKS=nan`, module docstring)."""
    monkeypatch.setenv("DIFFRAST_TRACED_CHECKS", "raise")


SHARED = pathlib.Path(__file__).resolve().parents[1].parent / "shared"


@pytest.fixture
def shared_dir():
    """The read-only ../shared folder; tests that need it skip when it is absent."""
    if not SHARED.is_dir():
        pytest.skip("../shared is not present")
    return SHARED
