"""Pose-estimation success rates: how often a 6-DoF pose fit recovers the pose, against the
size of the initial rotation error, for several fitting methods.

    python -m benchmarks.pose_success [--trials 50] [--levels 15,30,60,90,uniform]
        [--methods lm-soft,lm-anneal,lm-sigma,lm-pyramid,lm-hard,adam,multistart,multistart24,
                   multistart24-keep3,multistart60-keep3,multistart60-keep3-s4,
                   multistart240-keep3-s4,multistart240-keep3-first-s4,
                   multistart240-r24-keep3-first-s4]
        [--meshes builtin,lmo1,lmo6]
        [--size 64] [--seed 0] [-o benchmarks/pose_success]
    python -m benchmarks.pose_success --merge RUN.json [RUN.json ...] -o DIR
    python -m benchmarks.pose_success --start-coverage

Each trial (fixed seeds) draws a target pose (a uniformly random rotation, a translation of
up to 5 % of the object's diameter) of one mesh, renders the target with diffrast (soft,
σ = 1e-4), and starts the fit from the target pose rotated by the level's angle about a
random axis (or a uniformly random rotation for `uniform`) and moved by 5 % of the diameter
in a random direction. Success: rotation error < 1° and translation error < 1 % of the
diameter. Meshes: `builtin` (diffrast's asymmetric default object), `lmoN` (the scanned
vertex-coloured LM-O mesh N from `../shared/datasets/lmo_scene2_subset`, scaled to the
built-in object's size; skipped when absent), `lmoN@F` (that scan decimated to F faces, its
vertex colours carried over from the nearest scan vertex: the annealed and multi-start
methods' σ = 3e-3 candidate lists make the full 12k–31k-face scans too slow). Methods
(`METHOD[+fade]`): see `benchmarks.pose_methods`, which also counts the renders of a fit.
Each trial's row records, for the multi-starts, `winner`: the rank, by loss after the first
steps (after the last round, for `-r24`), of the start that won (0: the best).
Writes `pose_success.json`, `pose_success.md` (the table) and `pose_success.png` (success rate
against the perturbation), each atomically. `--merge` runs nothing: it writes the same three
files for the rows of earlier runs' `pose_success.json` (e.g. the halves of one experiment
run on separate cores with `--seed 0 --trials 25` and `--seed 25 --trials 25`); a trial in
two files must agree, and the files must share the image size. Under the table,
`pose_success.md` gives each cell's 95 % Clopper–Pearson interval and, for the multi-starts,
how many successes a start other than the best after the first steps won.
`--start-coverage` prints how far uniformly random rotations lie from the nearest start of
each multi-start grid (8, 24, 60 and 240 starts).
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys
import time

import numpy as np

from .pose_methods import METHODS, fit_pose, parse_method, start_grids

LEVELS = ("15", "30", "60", "90", "uniform")
DIAMETER = 1.9  # the built-in object's (its farthest vertex is at 0.95)
DATA = pathlib.Path(__file__).resolve().parents[1].parent / "shared" / "datasets" \
    / "lmo_scene2_subset"


def _dtype():
    """JAX's default float (float32; float64 with x64, as in the tests)."""
    import jax.numpy as jnp

    return np.dtype(jnp.zeros(()).dtype)


def _random_rotation(rng) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.random(random_state=rng).as_matrix()


def _axis_rotation(rng, degrees: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    axis = rng.normal(size=3)
    return Rotation.from_rotvec(math.radians(degrees) * axis / np.linalg.norm(axis)).as_matrix()


def _level_key(level: str) -> int:
    """A fixed number per level: its index in `LEVELS`, else its degrees (rounded) + 10."""
    return LEVELS.index(level) if level in LEVELS else 10 + round(float(level))


def _unit(rng) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def mesh(name: str):
    """A mesh of diameter `DIAMETER` centred at the origin (None when its data is absent).

    `lmoN@F` is the scan decimated to `F` faces (quadric error metric, through trimesh and
    fast-simplification, as `examples/lmo_pose.py` does), each new vertex taking the colour
    of the nearest vertex of the scan and vertex normals recomputed from the faces."""
    import jax.numpy as jnp

    import diffrast as dr

    if name == "builtin":
        return dr.default_object(dtype=_dtype())
    base, at, faces = name.partition("@")
    if not base.startswith("lmo") or not base[3:].isdigit() or (
            at and not (faces.isdigit() and int(faces) >= 4)):
        raise ValueError(f"--meshes: unknown mesh {name!r} (builtin, lmoN or lmoN@FACES)")
    path = DATA / "models" / f"obj_{int(base[3:]):06d}.ply"
    if not path.is_file():
        return None
    m = dr.load_mesh(path)
    v = np.asarray(m.vertices, np.float64)
    f = np.asarray(m.faces)
    normals, colors = m.normals, m.colors
    if faces and int(faces) < len(f):
        import scipy.spatial
        import trimesh

        small = trimesh.Trimesh(v, f, process=False).simplify_quadric_decimation(
            face_count=int(faces))
        nearest = scipy.spatial.cKDTree(v).query(np.asarray(small.vertices))[1]
        colors = None if colors is None else np.asarray(colors)[nearest]
        v, f, normals = np.asarray(small.vertices, np.float64), np.asarray(small.faces), None
    v = v - (v.max(0) + v.min(0)) / 2
    v = v * (DIAMETER / 2 / np.linalg.norm(v, axis=1).max())
    cast = lambda a: None if a is None else jnp.asarray(a, _dtype())  # noqa: E731
    out = dr.Mesh(cast(v), f, normals=cast(normals), colors=cast(colors))
    return out.with_vertex_normals() if normals is None else out


def scene_for(m, size: int):
    import diffrast as dr

    dtype = _dtype()
    f = lambda *v: np.asarray(v if len(v) > 1 else v[0], dtype)  # noqa: E731 (one float dtype)
    camera = dr.PerspectiveCamera(f(0.0, 0.0, 4.5), f(0.0, 0.0, 0.0), up=f(0.0, 1.0, 0.0),
                                  fov_y=f(35.0), near=f(0.1), far=f(100.0), width=size,
                                  height=size)
    lights = (dr.AmbientLight(color=f(1.0, 1.0, 1.0), intensity=f(0.3)),
              dr.PointLight(f(3.0, 4.0, 5.0), color=f(1.0, 1.0, 1.0), intensity=f(1.0),
                            attenuation=f(1.0, 0.0, 0.0)))
    material = dr.Material(color=f(0.7, 0.5, 0.3), ka=f(1.0), kd=f(0.8), ks=f(0.2),
                           shininess=f(20.0))
    return dr.Scene(m, camera, lights, material)


def trial_poses(level: str, seed: int):
    """`(target 4x4, initial 4x4)` of one trial."""
    rng = np.random.default_rng(seed)
    target = np.eye(4)
    target[:3, :3] = _random_rotation(rng)
    target[:3, 3] = 0.05 * DIAMETER * rng.uniform() * _unit(rng)
    initial = target.copy()
    R = _random_rotation(rng) if level == "uniform" else _axis_rotation(rng, float(level))
    initial[:3, :3] = target[:3, :3] @ R
    initial[:3, 3] = target[:3, 3] + 0.05 * DIAMETER * _unit(rng)
    return target.astype(_dtype()), initial.astype(_dtype())


def run_trial(scene, target_pose, initial_pose, method: str):
    """One fit (`pose_methods.fit_pose`); returns `(success, rotation error °, translation
    error, renders, seconds, winner)`, `winner` the rank (by loss after the first steps) of
    the multi-start that won (0: the best start; None for single starts)."""
    import fitting as ft

    start = time.perf_counter()
    r, renders = fit_pose(scene, target_pose, initial_pose, method)
    seconds = time.perf_counter() - start
    deg, dist = ft.synthetic.pose_error(r.scene.model, target_pose)
    return deg < 1.0 and dist < 0.01 * DIAMETER, deg, dist, renders, seconds, r.winner


def _devices() -> dict:
    """The devices the multi-start batches are spread over (`jax.devices()`)."""
    import jax

    return {"count": jax.device_count(), "platform": jax.devices()[0].platform}


def _write(path: pathlib.Path, text: str) -> None:
    import diffrast as dr

    with dr.atomic_path(path) as tmp:
        tmp.write_text(text)


def _plot(rows, levels, methods, meshes, path: pathlib.Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import diffrast as dr

    fig, ax = plt.subplots(figsize=(8.8, 4.0))
    x = np.arange(len(levels))
    colours = plt.get_cmap("tab20" if len(methods) > 10 else "tab10")
    by_cell = _cells(rows)
    for k, mesh_name in enumerate(meshes):  # a line style per mesh, a colour per method
        for j, method in enumerate(methods):
            cells = [[r["success"] for r in by_cell.get((mesh_name, method, lv), [])]
                     for lv in levels]
            if not any(cells):
                continue
            rates = [100 * np.mean(c) if c else np.nan for c in cells]
            ax.plot(x, rates, marker="o", color=colours(j), linestyle=("-", "--", ":", "-.")[k % 4],
                    label=f"{mesh_name} {method}")
    ax.set_xticks(x, [f"{lv}°" if lv != "uniform" else "uniform" for lv in levels])
    ax.set_xlabel("initial rotation error")
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(-2, 102)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    with dr.atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)


def _cells(rows) -> dict[tuple, list[dict]]:
    """The rows grouped by cell, `{(mesh, method, level): [row, ...]}`."""
    cells = {}
    for r in rows:
        cells.setdefault((r["mesh"], r["method"], r["level"]), []).append(r)
    return cells


def _cell_notes(rows, levels, methods, meshes) -> list[str]:
    """One line per cell: successes / trials, the 95 % Clopper–Pearson interval, for the
    multi-starts how many successes a start other than the best after the first steps won,
    the range of the failures' final rotation errors, the median renders and seconds."""
    from scipy.stats import beta

    by_cell, lines = _cells(rows), []
    for mesh_name in meshes:
        for method in methods:
            for lv in levels:
                cell = by_cell.get((mesh_name, method, lv))
                if not cell:
                    continue
                n, k = len(cell), sum(r["success"] for r in cell)
                low = beta.ppf(0.025, k, n - k + 1) if k else 0.0
                high = beta.ppf(0.975, k + 1, n - k) if k < n else 1.0
                line = (f"- {mesh_name} {method} {lv}: {k}/{n}, 95 % Clopper–Pearson "
                        f"{100 * low:.0f}–{100 * high:.0f} %")
                won = [r.get("winner") for r in cell if r["success"]]
                if any(w is not None for w in won):
                    line += f"; {sum(1 for w in won if w)} of the successes won by a later start"
                failed = [r["rotation_deg"] for r in cell if not r["success"]]
                if failed:
                    line += f"; failures end {min(failed):.0f}–{max(failed):.0f}° away"
                line += (f"; median {np.median([r['renders'] for r in cell]):.0f} renders, "
                         f"{np.median([r['seconds'] for r in cell]):.0f} s per fit")
                lines.append(line)
    return lines


def start_coverage(rotvecs: np.ndarray, samples: int = 200_000, seed: int = 0) -> dict:
    """How far uniformly random rotations lie from the nearest of `rotvecs` (`[S 3]`):
    `{max, median}` in degrees and the fractions within 30° and 60° (`samples` draws)."""
    from scipy.spatial.transform import Rotation

    draws = Rotation.random(samples, random_state=seed)
    nearest = np.min([np.degrees((draws * Rotation.from_rotvec(v).inv()).magnitude())
                      for v in rotvecs], axis=0)
    return {"max": float(nearest.max()), "median": float(np.median(nearest)),
            "within30": float(np.mean(nearest < 30)), "within60": float(np.mean(nearest < 60))}


def _write_outputs(rows, args, levels, methods, meshes, seconds, plot: bool = True,
                   devices: dict | list | None = None) -> list[str]:
    """Write the table, JSON and (with `plot`) the plot of the rows so far; returns the
    table's lines. `devices`: the runs' (default: this process's, `_devices()`)."""
    devices = _devices() if devices is None else devices
    count = devices["count"] if isinstance(devices, dict) else "/".join(
        str(d and d.get("count")) for d in devices)
    out = pathlib.Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    by_cell = _cells(rows)
    table = ["| mesh | method | " + " | ".join(f"{lv}°" if lv != "uniform" else "uniform"
                                               for lv in levels) + " | renders (median) |",
             "|---|---|" + "---|" * len(levels) + "---|"]
    for mesh_name in meshes:
        for method in methods:
            sel = [r for lv in levels for r in by_cell.get((mesh_name, method, lv), [])]
            if not sel:
                continue
            cells = []
            for lv in levels:
                got = [r["success"] for r in by_cell.get((mesh_name, method, lv), [])]
                cells.append(f"{100 * np.mean(got):.0f} % ({len(got)})" if got else "–")
            table.append(f"| {mesh_name} | {method} | " + " | ".join(cells)
                         + f" | {np.median([r['renders'] for r in sel]):.0f} |")
    header = (f"Pose success rates (trials per cell in parentheses, {args.size}², seeds from "
              f"{args.seed}; success = rotation < 1° and translation < 1 % of the diameter; "
              f"{seconds:.0f} s; multi-start over {count} device(s))\n\n")
    _write(out / "pose_success.md", header + "\n".join(table) + "\n\n"
           + "\n".join(_cell_notes(rows, levels, methods, meshes)) + "\n")
    _write(out / "pose_success.json", json.dumps(
        {"trials": args.trials, "size": args.size, "seed": args.seed, "levels": levels,
         "methods": methods, "meshes": meshes, "rows": rows, "seconds": seconds,
         "devices": devices},
        indent=2) + "\n")
    if plot:
        _plot(rows, levels, methods, meshes, out / "pose_success.png")
    return table


def merge(paths) -> tuple[list[dict], dict]:
    """The rows of several runs' `pose_success.json` (each trial once, in first-seen order)
    and the merged run's `{size, seed, trials, levels, methods, meshes, seconds}`; a
    ValueError names a file that cannot be read, a size that differs, or a trial whose rows
    differ."""
    rows, seen, sizes, seeds, seconds, devices = [], {}, set(), [], 0.0, []
    for path in paths:
        try:
            data = json.loads(pathlib.Path(path).read_text())
            file_rows, size = data["rows"], int(data["size"])
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise ValueError(f"{path}: not a pose_success.json ({e})") from None
        sizes.add(size)
        seeds.append(int(data.get("seed", 0)))
        seconds += float(data.get("seconds", 0.0))
        if data.get("devices") not in devices:
            devices.append(data.get("devices"))
        for row in file_rows:
            key = (row["mesh"], row["level"], row["method"], row["seed"])
            if key in seen:
                if {k: v for k, v in seen[key].items() if k != "seconds"} != {
                        k: v for k, v in row.items() if k != "seconds"}:
                    raise ValueError(f"{path}: trial {key} differs from an earlier file's")
                continue
            seen[key] = row
            rows.append(row)
    if len(sizes) > 1:
        raise ValueError(f"the runs have different image sizes {sorted(sizes)}")
    first = lambda field: list(dict.fromkeys(r[field] for r in rows))  # noqa: E731
    levels = sorted(first("level"), key=lambda lv: (lv == "uniform",
                                                    0.0 if lv == "uniform" else float(lv)))
    meta = dict(size=sizes.pop() if sizes else 64, seed=min(seeds, default=0),
                trials=max(map(len, _cells(rows).values()), default=0), levels=levels,
                methods=first("method"), meshes=first("mesh"), seconds=seconds,
                devices=devices[0] if len(devices) == 1 else devices)
    return rows, meta


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=50, help="trials per level (50)")
    p.add_argument("--levels", default=",".join(LEVELS), help="rotation levels (degrees, uniform)")
    p.add_argument("--methods", default=",".join(METHODS), help=f"methods ({', '.join(METHODS)})")
    p.add_argument("--meshes", default="builtin,lmo1,lmo6",
                   help="meshes (builtin, lmoN, lmoN@FACES)")
    p.add_argument("--size", type=int, default=64, help="image size in pixels (64)")
    p.add_argument("--seed", type=int, default=0, help="first trial seed (0)")
    p.add_argument("-o", "--output", default="benchmarks/pose_success", help="output folder")
    p.add_argument("--start-coverage", action="store_true",
                   help="print how far random rotations lie from the multi-start grids")
    p.add_argument("--merge", nargs="+", metavar="RUN.json",
                   help="write the outputs of earlier runs' rows instead of running")
    args = p.parse_args(argv)
    if args.start_coverage:
        names = {"multistart": "multistart (8)", "multistart24": "multistart24 (cube group)",
                 "multistart60": "multistart60 (icosahedral group)",
                 "multistart240": "multistart240 (rotation_starts)"}
        for key, rotvecs in start_grids().items():
            name = names[key]
            c = start_coverage(rotvecs)
            print(f"{name}: nearest start at most {c['max']:.1f}°, median {c['median']:.1f}°; "
                  f"{100 * c['within30']:.0f} % within 30°, {100 * c['within60']:.0f} % within "
                  f"60° (200,000 uniform rotations)")
        return 0
    if args.merge:
        try:
            rows, meta = merge(args.merge)
        except ValueError as e:
            p.error(f"--merge: {e}")
        for field in ("size", "seed", "trials"):
            setattr(args, field, meta[field])
        table = _write_outputs(rows, args, meta["levels"], meta["methods"], meta["meshes"],
                               meta["seconds"], devices=meta["devices"])
        print("\n".join(table))
        print(f"wrote {args.output}/pose_success.md, .json, .png")
        return 0
    levels = args.levels.split(",")
    methods = args.methods.split(",")
    for lv in levels:
        if lv != "uniform" and not lv.replace(".", "", 1).isdigit():
            p.error(f"--levels: {lv!r} is not a number of degrees or 'uniform'")
    for m in methods:
        try:
            parse_method(m)
        except ValueError as e:
            p.error(f"--methods: {e}")
    import diffrast as dr

    dr.enable_compile_cache()
    meshes = {}
    for name in args.meshes.split(","):
        try:
            m = mesh(name)
        except ValueError as e:
            p.error(str(e))
        if m is None:
            print(f"pose_success: {name} skipped (no data in {DATA})", file=sys.stderr)
        else:
            meshes[name] = scene_for(m, args.size)
    rows, start = [], time.perf_counter()
    for mesh_name, scene in meshes.items():
        for lv in levels:
            for method in methods:
                for k in range(args.trials):
                    # The level's own number, not its place in --levels: every run pairs
                    # its trials with every other run's.
                    seed = args.seed + 1000 * _level_key(lv) + k
                    target_pose, initial_pose = trial_poses(lv, seed)
                    ok, deg, dist, renders, seconds, winner = run_trial(
                        scene, target_pose, initial_pose, method)
                    rows.append(dict(mesh=mesh_name, level=lv, method=method, seed=seed,
                                     success=bool(ok), rotation_deg=deg,
                                     translation=dist / DIAMETER, renders=renders,
                                     seconds=seconds, winner=winner))
                    print(f"  {mesh_name} {lv} {method} trial {k + 1}/{args.trials}: "
                          f"{'success' if ok else 'failure'} ({deg:.1f}°, {seconds:.0f} s)",
                          file=sys.stderr, flush=True)
                    # Every trial's row is kept on disk (kill-safe); the plot once per cell.
                    _write_outputs(rows, args, levels, methods, list(meshes),
                                   time.perf_counter() - start, plot=k + 1 == args.trials)
                cell = rows[-args.trials:]
                rate = np.mean([r["success"] for r in cell])
                print(f"{mesh_name:8s} {lv:>7s} {method:10s} success {100 * rate:5.1f} % "
                      f"({args.trials} trials, median "
                      f"{np.median([r['renders'] for r in cell]):.0f} renders, "
                      f"{np.mean([r['seconds'] for r in cell]):.1f} s/fit)", flush=True)
    table = _write_outputs(rows, args, levels, methods, list(meshes),
                           time.perf_counter() - start)
    out = pathlib.Path(args.output)
    print("\n".join(table))
    print(f"wrote {out}/pose_success.md, .json, .png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
