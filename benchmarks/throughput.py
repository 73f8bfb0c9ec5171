"""Throughput of batches over devices: renders/s and fits/s against batch size and device count.

    python -m benchmarks.throughput [--devices 1,2] [--batches 1,4,16,64]
        [--fit-batches 1,4,16] [--size 64] [--steps 3] [--repeats 3] [--quick]
        [-o benchmarks/throughput.json] [--md benchmarks/throughput.md]

Each device count runs in a process of its own (`XLA_FLAGS=--xla_force_host_platform_device_count=N`
must be set before JAX starts; on a GPU machine the count is the GPUs'), which measures:

* **renders**: a batch of `B` poses of `dr.icosphere(3)` (1,280 faces) at `size`², soft
  (σ = γ = 1e-4), Phong, rendered by `jax.jit(lambda xs: dr.sharded_map(render, xs))`: the
  batch spread over the devices, `jax.lax.map` within each (CPU). Capacity planned on the
  host (`dr.plan_batch_capacity`). `compile_s` is `lower + compile`; the time is the
  minimum of `repeats` calls after one warm-up call; renders/s = `B / time`.
* **fits**: a multi-start pose fit (`fitting.driver.run_batch`, the path of
  `fitting.fit(starts=B)`: Levenberg–Marquardt, 6-DoF `Rigid` pose, soft σ = 1e-4, the
  same scene at `size`²) of `B` starts for `steps` steps; the first run compiles
  (`first_s`), the next `repeats` runs are timed (minimum); fits/s = `B / time` (`steps`
  LM steps per fit, each 7 renders: one residual evaluation and 6 Jacobian columns).

The machine's other load is recorded (load average); on a shared machine the ratios are
noisy. Writes the JSON (every measurement, the command, machine, versions, commit) and a
markdown table.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import time

HERE = pathlib.Path(__file__).resolve().parent


def _scene(size: int):
    import jax.numpy as jnp

    import diffrast as dr

    camera = dr.PerspectiveCamera(jnp.array([0.0, 0.0, 3.0]), jnp.zeros(3),
                                  jnp.array([0.0, 1.0, 0.0]), fov_y=45.0, width=size,
                                  height=size)
    lights = (dr.AmbientLight(color=jnp.ones(3), intensity=jnp.asarray(0.3)),
              dr.PointLight(jnp.array([2.0, 2.0, 2.0]), color=jnp.ones(3),
                            intensity=jnp.asarray(1.0), attenuation=jnp.array([1.0, 0.0, 0.0])))
    material = dr.Material(color=jnp.array([0.8, 0.6, 0.4]), ka=jnp.asarray(0.2),
                           kd=jnp.asarray(0.7), ks=jnp.asarray(0.4),
                           shininess=jnp.asarray(32.0))
    return dr.Scene(dr.icosphere(3), camera, lights, material)


def _posed(scene, x):
    """`scene` with the model `T(x[3:]) · R(x[:3])` (rotation vector, translation)."""
    import dataclasses

    import diffrast as dr

    model = dr.transforms.compose(dr.transforms.translate(x[3:]),
                                  dr.transforms.rotation_from_rotvec(x[:3]))
    return dataclasses.replace(scene, model=model)


def _poses(batch: int, seed: int = 0):
    import numpy as np

    rng = np.random.default_rng(seed)
    return np.concatenate([0.3 * rng.standard_normal((batch, 3)),
                           0.1 * rng.standard_normal((batch, 3))], axis=1).astype(np.float32)


def measure_renders(batch: int, size: int, repeats: int) -> dict:
    import jax
    import jax.numpy as jnp

    import diffrast as dr

    scene = _scene(size)
    xs = jnp.asarray(_poses(batch))
    base = dr.RenderSettings(mode="soft", sigma=1e-4, gamma=1e-4)
    capacity = dr.plan_batch_capacity(lambda x: _posed(scene, x), xs, settings=base)
    settings = dr.RenderSettings(mode="soft", sigma=1e-4, gamma=1e-4, capacity=capacity)

    def render(x):
        return dr.render(_posed(scene, x), settings).rgb

    fn = jax.jit(lambda xs: dr.sharded_map(render, xs))
    t0 = time.perf_counter()
    compiled = fn.lower(xs).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(xs))  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(xs))
        times.append(time.perf_counter() - t0)
    best = min(times)
    return {"kind": "renders", "batch": batch, "compile_s": compile_s, "times_s": times,
            "min_s": best, "per_s": batch / best, "capacity": capacity}


def measure_fits(batch: int, size: int, steps: int, repeats: int) -> dict:
    import numpy as np

    import diffrast as dr
    import fitting as ft

    scene = _scene(size)
    settings = dr.RenderSettings(mode="soft", sigma=1e-4, gamma=1e-3)
    truth = _posed(scene, np.zeros(6, np.float32))
    target = ft.Target(dr.render(truth, settings).rgb)
    start = _posed(scene, np.array([0.2, -0.1, 0.1, 0.05, 0.0, -0.05], np.float32))
    params = ft.Params.create(start, ft.Free(lambda s: s.model, ft.Rigid))
    rng = np.random.default_rng(1)
    ys = 0.1 * rng.standard_normal((batch, params.size))
    objective = ft.Objective.create(params, [target], settings).replan(ys)
    solver = ft.solvers.LevenbergMarquardt(rtol=1e-12, atol=1e-14)  # runs all `steps`

    def run():
        t0 = time.perf_counter()
        r = ft.driver.run_batch(objective, solver, ys, max_steps=steps, progress=False)
        if r.steps != steps:
            raise RuntimeError(f"the fits stopped after {r.steps} of {steps} steps "
                               f"({r.stopped})")
        return time.perf_counter() - t0

    first = run()
    times = [run() for _ in range(repeats)]
    best = min(times)
    return {"kind": "fits", "batch": batch, "steps": steps, "first_s": first,
            "compile_s": max(first - best, 0.0), "times_s": times, "min_s": best,
            "per_s": batch / best}


def worker(args) -> dict:
    """Every measurement of one process (one device count)."""
    import jax

    import diffrast as dr

    if args.cache:
        dr.enable_compile_cache()
    rows = []
    for b in args.batches:
        rows.append(measure_renders(b, args.size, args.repeats))
        print(f"  {jax.device_count()} devices, renders, batch {b}: "
              f"{rows[-1]['per_s']:.1f}/s", file=sys.stderr, flush=True)
    for b in args.fit_batches:
        rows.append(measure_fits(b, args.size, args.steps, args.repeats))
        print(f"  {jax.device_count()} devices, fits, batch {b}: "
              f"{rows[-1]['per_s']:.2f}/s", file=sys.stderr, flush=True)
    return {"devices": jax.device_count(), "platform": jax.devices()[0].platform,
            "rows": rows}


def _ints(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers; got {text!r}")
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"expected positive integers; got {text!r}")
    return values


def table(results: list[dict]) -> list[str]:
    """The markdown table: one row per (kind, batch), one column pair per device count."""
    counts = [r["devices"] for r in results]
    lines = ["| what | batch | " + " | ".join(f"{n} device{'s' * (n > 1)}: per s (compile s)"
                                              for n in counts) + " | speed-up |",
             "|---|---|" + "---|" * len(counts) + "---|"]
    keys = sorted({(row["kind"], row["batch"]) for r in results for row in r["rows"]},
                  key=lambda k: (k[0] != "renders", k[1]))
    for kind, batch in keys:
        cells, rates = [], []
        for r in results:
            row = next((x for x in r["rows"] if (x["kind"], x["batch"]) == (kind, batch)), None)
            cells.append("–" if row is None else f"{row['per_s']:.3g} ({row['compile_s']:.1f})")
            rates.append(None if row is None else row["per_s"])
        speedup = (f"{rates[-1] / rates[0]:.2f}×" if len(rates) > 1 and None not in
                   (rates[0], rates[-1]) else "–")
        unit = "renders" if kind == "renders" else "fits"
        lines.append(f"| {unit} | {batch} | " + " | ".join(cells) + f" | {speedup} |")
    return lines


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--devices", type=_ints, default=[1, 2], help="device counts (1,2)")
    p.add_argument("--batches", type=_ints, default=[1, 4, 16, 64],
                   help="render batch sizes (1,4,16,64)")
    p.add_argument("--fit-batches", type=_ints, default=[1, 4, 16],
                   help="multi-start sizes (1,4,16)")
    p.add_argument("--size", type=int, default=64, help="image size (64)")
    p.add_argument("--steps", type=int, default=3, help="LM steps per fit (3)")
    p.add_argument("--repeats", type=int, default=3, help="timed runs (3)")
    p.add_argument("--quick", action="store_true",
                   help="32², batches 1,4, fit batches 1,4, 2 steps, 1 repeat")
    p.add_argument("--no-cache", dest="cache", action="store_false",
                   help="no persistent compilation cache (compile times then are cold)")
    p.add_argument("-o", "--output", default=str(HERE / "throughput.json"), help="JSON output")
    p.add_argument("--md", default=str(HERE / "throughput.md"), help="markdown table output")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.quick:
        args.size, args.batches, args.fit_batches, args.steps, args.repeats = \
            32, [1, 4], [1, 4], 2, 1
    if args.worker:
        print(json.dumps(worker(args)))
        return 0
    from benchmarks.machine import git_commit, machine_info

    results, start = [], time.perf_counter()
    for n in args.devices:
        env = dict(os.environ, XLA_FLAGS=(os.environ.get("XLA_FLAGS", "")
                                          + f" --xla_force_host_platform_device_count={n}"))
        cmd = [sys.executable, "-m", "benchmarks.throughput", "--worker",
               "--batches", ",".join(map(str, args.batches)),
               "--fit-batches", ",".join(map(str, args.fit_batches)),
               "--size", str(args.size), "--steps", str(args.steps),
               "--repeats", str(args.repeats)] + ([] if args.cache else ["--no-cache"])
        print(f"throughput: {n} device(s)", file=sys.stderr, flush=True)
        proc = subprocess.run(cmd, env=env, cwd=HERE.parent, stdout=subprocess.PIPE,
                              text=True, check=False)
        if proc.returncode:
            print(f"throughput: the {n}-device run failed (exit {proc.returncode})",
                  file=sys.stderr)
            return 1
        results.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    lines = table(results)
    info = {"date": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "commit": git_commit(),
            "command": "python -m benchmarks.throughput " + " ".join(argv or sys.argv[1:]),
            "machine": machine_info(), "size": args.size, "steps": args.steps,
            "repeats": args.repeats, "seconds": time.perf_counter() - start,
            "results": results}
    import diffrast as dr

    with dr.atomic_path(args.output) as tmp:
        pathlib.Path(tmp).write_text(json.dumps(info, indent=2) + "\n")
    header = (f"Throughput ({args.size}², 1,280 faces, soft σ=1e-4; fits: {args.steps} LM "
              f"steps, 6-DoF pose; per s = batch / min time of {args.repeats}; compile s in "
              f"parentheses; {info['commit']}, {info['date']})\n\n")
    with dr.atomic_path(args.md) as tmp:
        pathlib.Path(tmp).write_text(header + "\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"wrote {args.output}, {args.md}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
