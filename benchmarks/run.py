"""diffrast benchmark suite: one entry point, a printed table and a JSON file.

    python -m benchmarks.run [--quick] [--out benchmarks/results.json]
        [--sizes 64,128,256,512] [--faces 1280,5120,20480,81920,327680]
        [--modes hard,soft] [--sigmas 1e-4,1e-5] [--batch 1,8] [--repeats 5]
        [--max-slots 64M] [--llvmpipe | --no-llvmpipe] [--targets | --no-targets]
        [--fit] [--startup] [--profile] [--write-results benchmarks/RESULTS.md]
    python -m benchmarks.run --from-json benchmarks/results.json --write-results RESULTS.md

The scene (PyTorch3D's shared benchmark meshes, see docs in benchmarks/README.md): an
ico-sphere (`dr.icosphere(n)`, n = 3..7 → 1,280 … 327,680 faces) of radius 1 at the origin,
a perspective camera at eye (0, 0, 3) looking at the origin, fov_y 45°, an ambient light plus
one point light at (2, 2, 2), Phong shading (per-pixel) with Phong specular, back-face culling.

For every (mode, faces, size, batch) the suite plans the fragment capacity on the host, then
times, separately, the forward pass (rgb + alpha) and the forward+backward pass
(`jax.value_and_grad` of a scalar image loss w.r.t. one pytree holding the vertices, the pose
(rotation vector + translation of the model matrix), the point light's position and the
material). Protocol: `jax.jit(f).lower(...).compile()` wall time is the compile time; then a
warm-up call, then ≥ 3 timed calls with `block_until_ready`; min and median are reported.
Memory: `compiled.memory_analysis()` (temp + argument + output bytes) and the process's peak
RSS above the RSS before the warm-up (`resource.getrusage`, after resetting the kernel's
high-water mark through /proc/self/clear_refs where allowed).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import pathlib
import sys

import jax

from .cases import Runner, header, run_grid, run_target_cases
from .fits import fit_benchmarks
from .machine import git_commit, machine_info, versions
from .profiling import profile_stages, recompile_check
from .report import write_markdown
from .scenes import BATCH_METHODS, FACES_TO_LEVEL, scene_record
from .startup import startup_benchmarks
from .targets import evaluate_targets

SCHEMA = "diffrast-benchmarks/1"

FULL = dict(sizes=[64, 128, 256, 512], faces=[1280, 5120, 20480, 81920, 327680],
            modes=["hard", "soft"], sigmas=[1e-4, 1e-5], batch=[1, 8], repeats=5)
QUICK = dict(sizes=[64, 128], faces=[1280, 5120], modes=["hard", "soft"], sigmas=[1e-4],
             batch=[1], repeats=3)
COVERAGE_RADII = (0.25, 0.5, 0.75, 1.0)


def _ints(s):
    return [int(x) for x in s.split(",") if x.strip()]


def _floats(s):
    return [float(x) for x in s.split(",") if x.strip()]


def _slots(s):
    s = s.strip().upper()
    mult = {"K": 1 << 10, "M": 1 << 20, "G": 1 << 30}.get(s[-1:], 1)
    return int(float(s[:-1] if s[-1:] in "KMG" else s) * mult)


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.run", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true",
                   help="small grid (64,128 px; 1,280 and 5,120 faces; σ 1e-4; batch 1; 3 "
                        "repeats); implies --no-targets unless --targets is given")
    p.add_argument("--out", default="benchmarks/results.json", help="JSON output path")
    p.add_argument("--sizes", type=_ints, help="image sizes (square), e.g. 64,128,256,512")
    p.add_argument("--faces", type=_ints, help="ico-sphere face counts (20·4^n)")
    p.add_argument("--modes", type=lambda s: [x.strip() for x in s.split(",")],
                   help="hard,soft")
    p.add_argument("--sigmas", type=_floats, help="soft σ = γ values (default 1e-4,1e-5)")
    p.add_argument("--batch", type=_ints, help="batch sizes (camera eyes), e.g. 1,8")
    p.add_argument("--batch-method", choices=BATCH_METHODS, default="map",
                   help="how a batch is rendered: jax.lax.map (default) or jax.vmap")
    p.add_argument("--repeats", type=int, help="timed runs per measurement (≥ 3 for the "
                   "protocol; default 5, or 3 with --quick)")
    p.add_argument("--max-slots", type=_slots, default=_slots("64M"),
                   help="skip cases whose planned fragment slots × batch exceed this (64M)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--llvmpipe", dest="llvmpipe", action="store_true", default=None,
                   help="time Mesa llvmpipe side by side (default: on when EGL works)")
    g.add_argument("--no-llvmpipe", dest="llvmpipe", action="store_false")
    g2 = p.add_mutually_exclusive_group()
    g2.add_argument("--targets", dest="targets", action="store_true", default=None,
                    help="also run the target experiments on the standard scene: standard "
                         "cases, face sweep at the standard size, radius sweep, recompile "
                         "count (default: on, off with --quick)")
    g2.add_argument("--no-targets", dest="targets", action="store_false")
    p.add_argument("--std-faces", type=int, default=20480, help=argparse.SUPPRESS)
    p.add_argument("--std-size", type=int, default=256, help=argparse.SUPPRESS)
    p.add_argument("--radii", type=_floats, default=list(COVERAGE_RADII),
                   help="sphere radii of the covered-pixels sweep (default 0.25,0.5,0.75,1)")
    p.add_argument("--fit", action="store_true", help="time the pose and light+material fits")
    p.add_argument("--startup", action="store_true",
                   help="time cold and warm processes (empty, then warm persistent "
                        "compilation cache): diffrast demo, diffrast render, the pose fit")
    p.add_argument("--profile", action="store_true",
                   help="time the render stages of the standard soft (and hard) case")
    p.add_argument("--resume", action="store_true",
                   help="reuse the finished cases of an existing --out JSON (same machine!)")
    p.add_argument("--write-results", metavar="MD", help="also write a markdown report")
    p.add_argument("--from-json", metavar="JSON",
                   help="no measurements: render --write-results from an earlier JSON")
    a = p.parse_args(argv)
    base = QUICK if a.quick else FULL
    for k in ("sizes", "faces", "modes", "sigmas", "batch", "repeats"):
        if getattr(a, k) is None:
            setattr(a, k, base[k])
    if a.targets is None:
        a.targets = not a.quick
    for m in a.modes:
        if m not in ("hard", "soft"):
            p.error(f"--modes: unknown mode {m!r} (hard, soft)")
    for f in a.faces + [a.std_faces]:
        if f not in FACES_TO_LEVEL:
            p.error(f"--faces: {f} is not an ico-sphere face count 20·4^n (1280, 5120, 20480, "
                    "81920, 327680)")
    if a.repeats < 1:
        p.error("--repeats must be ≥ 1")
    if a.llvmpipe is None:
        a.llvmpipe = True  # on by default; silently off (with the reason) when EGL fails
        a.llvmpipe_explicit = False
    else:
        a.llvmpipe_explicit = a.llvmpipe
    return a


def main(argv=None, log=print) -> dict:
    a = parse_args(argv)
    if a.from_json:
        results = json.loads(pathlib.Path(a.from_json).read_text())
        if not a.write_results:
            raise SystemExit("--from-json needs --write-results")
        write_markdown(results, a.write_results)
        log(f"wrote {a.write_results}")
        return results
    runner = Runner(a, log)
    if a.llvmpipe_explicit and not runner.gl.enabled:
        log(f"warning: --llvmpipe asked for but unavailable: {runner.gl.reason}")
    results = new_results(a, argv, runner.gl)
    out_path = pathlib.Path(a.out)
    if a.resume and out_path.exists():
        runner.resume(out_path)
        log(f"resuming: {len(runner.cases)} finished cases from {out_path}")

    def save():
        save_results(results, runner, out_path)

    log(f"diffrast benchmarks — {results['machine']['cpu_model']}, "
        f"{results['machine']['cores']} cores, jax {jax.__version__}; llvmpipe "
        f"{'on: ' + runner.gl.info['GL_RENDERER'] if runner.gl.enabled else 'off'}")
    log(header())
    try:
        run_grid(runner, save)
        if a.targets:
            log("targets: standard cases, face sweep, radius sweep")
            run_target_cases(runner, save)
            log("targets: recompile check")
            try:
                results["recompile"] = recompile_check(a.std_size, a.std_faces)
            except Exception as exc:  # noqa: BLE001
                results["recompile"] = {"error": f"{type(exc).__name__}: {exc}"[:2000]}
            save()
        if a.fit:
            log("fit benchmarks")
            results["fit"] = fit_benchmarks(log)
            save()
        if a.startup:
            log("startup: cold and warm processes (persistent compilation cache)")
            results["startup"] = startup_benchmarks(log)
            save()
        if a.profile:
            log("profile: stages of the standard cases")
            results["profile"] = []
            for mode, sigma in (("soft", 1e-4), ("hard", None)):
                try:
                    results["profile"].append(profile_stages(a.std_faces, a.std_size, mode,
                                                             sigma, a.repeats))
                except Exception as exc:  # noqa: BLE001
                    results["profile"].append({"mode": mode, "sigma": sigma,
                                               "error": f"{type(exc).__name__}: {exc}"[:2000]})
                save()
        results["targets"] = evaluate_targets(runner, results)
        save()
    finally:
        runner.gl.release()
    log("")
    log("targets:")
    for t in results["targets"]:
        log(target_line(t))
    log(f"wrote {out_path}")
    if a.write_results:
        write_markdown(results, a.write_results)
        log(f"wrote {a.write_results}")
    return results


def new_results(a, argv, gl) -> dict:
    """The results JSON before any case: when, how, where, with what, and the scene."""
    return {
        "schema": SCHEMA,
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "commit": git_commit(),
        "command": "python -m benchmarks.run " + " ".join(sys.argv[1:] if argv is None
                                                          else argv),
        "machine": machine_info(), "versions": versions(gl),
        "config": {k: getattr(a, k) for k in ("sizes", "faces", "modes", "sigmas", "batch",
                                              "batch_method", "repeats", "max_slots",
                                              "llvmpipe", "quick", "targets", "fit", "startup",
                                              "profile", "std_faces", "std_size", "radii")},
        "scene": scene_record(),
        "llvmpipe": {"enabled": gl.enabled, "reason": gl.reason, "info": gl.info},
        "cases": [],
    }


def save_results(results: dict, runner: Runner, out_path: pathlib.Path) -> None:
    """Write `results` with the runner's cases so far (atomically: a crash keeps the last)."""
    results["cases"] = list(runner.cases.values())
    results["machine"]["loadavg_end"] = list(os.getloadavg())
    out_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_path.with_suffix(out_path.suffix + ".tmp")
    tmp.write_text(json.dumps(results, indent=1, default=str))
    tmp.replace(out_path)


def target_line(t) -> str:
    """One target as the console summary prints it."""
    res = {True: "PASS", False: "FAIL", None: "n/a "}[t["passed"]]
    val = "-" if t["value"] is None else f"{t['value']:.3g}{t['unit']}"
    return (f"  [{res}] {t['description']}: {val}"
            + (f" ({t['detail']})" if isinstance(t["detail"], str) else ""))


if __name__ == "__main__":
    main()
