"""Cold and warm processes: what a user pays per command with the persistent compilation cache.

`startup_benchmarks` runs each command twice in a fresh subprocess against one new, empty cache
folder (`DIFFRAST_CACHE_DIR`): the first run compiles and stores its programs ("cold"), the
second loads them ("warm"). Commands: `diffrast demo`, `diffrast render` of the default scene
file at 256², and the `--fit` benchmark's 6-DoF pose fit at 128² (`python -m
benchmarks.startup pose`, which enables the cache as the command line does). Each record has
the wall time of the whole process (interpreter start to exit) and the time the command itself
reports, plus the cache folder's size after the cold run.
"""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time


def _run(argv: list[str], env: dict, cwd: str) -> dict:
    t0 = time.perf_counter()
    out = subprocess.run(argv, env=env, cwd=cwd, capture_output=True, text=True, timeout=900)
    wall = time.perf_counter() - t0
    rec = {"wall_s": wall, "returncode": out.returncode}
    if out.returncode != 0:
        rec["error"] = (out.stderr or out.stdout)[-1500:]
    for line in out.stdout.splitlines():
        if line.startswith("{") and line.endswith("}"):
            rec.update(json.loads(line))
        if "total " in line and line.rstrip().endswith(" s"):  # `diffrast demo`'s summary
            try:
                rec["reported_s"] = float(line.rsplit("total ", 1)[1].split()[0])
            except ValueError:
                pass
        if line.startswith("rendered ") or "rendered in" in line:
            try:
                rec["reported_s"] = float(line.split(" in ")[-1].split()[0])
            except ValueError:
                pass
    return rec


def startup_benchmarks(log=print) -> dict:
    """Cold/warm wall times of demo, render and the pose fit (see the module docstring)."""
    from diffrast import scene_file as sf

    root = pathlib.Path(__file__).resolve().parents[1]
    res = {}
    with tempfile.TemporaryDirectory(prefix="diffrast-startup-") as tmp:
        tmp = pathlib.Path(tmp)
        scene_file = tmp / "scene.toml"
        sf.dump_scene_file(sf.with_overrides(sf.default_scene(), width=256, height=256),
                           scene_file)
        exe = str(pathlib.Path(sys.executable).with_name("diffrast"))
        if not pathlib.Path(exe).exists():
            exe = None
        cli = [exe] if exe else [sys.executable, "-m", "fitting.app"]
        commands = {
            "demo": cli + ["demo", "--out", str(tmp / "demo")],
            "render": cli + ["render", str(scene_file), "-o", str(tmp / "render.png")],
            "pose_fit": [sys.executable, "-m", "benchmarks.startup", "pose"],
        }
        for name, argv in commands.items():
            cache = tmp / f"cache-{name}"
            env = {k: v for k, v in os.environ.items()
                   if not k.startswith(("DIFFRAST_NO_COMPILE_CACHE", "JAX_COMPILATION_CACHE"))}
            env["DIFFRAST_CACHE_DIR"] = str(cache)
            env["PYTHONPATH"] = str(root) + os.pathsep + env.get("PYTHONPATH", "")
            cold = _run(argv, env, str(tmp))
            size = sum(p.stat().st_size for p in cache.glob("*")) if cache.exists() else 0
            warm = _run(argv, env, str(tmp))
            res[name] = {"command": " ".join(argv[1:] if exe else argv), "cold": cold,
                         "warm": warm, "cache_bytes": size}
            log(f"  {name}: cold {cold['wall_s']:.1f} s, warm {warm['wall_s']:.1f} s wall "
                f"(cache {size / 1e6:.1f} MB)"
                + ("" if cold["returncode"] == warm["returncode"] == 0 else "  FAILED"))
    return res


def _pose_fit_once() -> None:
    """One pose fit as in `benchmarks.fits` (the `--fit` case), in this process, with the
    persistent cache on; prints one JSON line: its time, result, and where the fit's time
    went before any step ran: seconds of tracing, lowering to MLIR and XLA compilation (which
    includes loading from the persistent cache: `cache_retrieval_s`), and the number of
    programs compiled or loaded (`programs`), all counted from `fit` on (not the set-up)."""
    t0 = time.perf_counter()
    import diffrast as dr

    dr.enable_compile_cache()
    from .fits import pose_problem, run_pose_fit
    from .harness import COMPILE_EVENT, jax_events

    phase_of = {  # JAX's monitoring events -> the JSON line's keys (seconds, summed)
        "/jax/core/compile/jaxpr_trace_duration": "trace_s",
        "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower_s",
        COMPILE_EVENT: "backend_compile_s",
        "/jax/compilation_cache/cache_retrieval_time_sec": "cache_retrieval_s",
    }
    problem = pose_problem(128)
    t1 = time.perf_counter()
    with jax_events() as events:
        result, deg, dist = run_pose_fit(problem)
    phases = {key: sum(d for e, _, d in events if e == event) for event, key in phase_of.items()}
    phases["programs"] = sum(e == COMPILE_EVENT for e, _, _ in events)
    print(json.dumps({"reported_s": time.perf_counter() - t1, **phases,
                      "process_s": time.perf_counter() - t0, "steps": int(result.steps),
                      "stopped": result.stopped, "rotation_error_deg": deg,
                      "translation_error": dist,
                      "converged": bool(deg < 1.0 and dist < 0.01)}))


if __name__ == "__main__":
    if sys.argv[1:] == ["pose"]:
        _pose_fit_once()
    else:
        print(json.dumps(startup_benchmarks(), indent=1))
