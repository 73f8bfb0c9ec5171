"""How far a soft-silhouette pose fit moves the depth, against σ: the dilation bias of SoftRas.

    python -m benchmarks.silhouette_bias [--image 79] [--object 1] [--size 96] [--faces 1500]
        [--sigmas 1e-3,3e-4,1e-4,3e-5,1e-5,3e-6,1e-6,3e-7] [--steps 30]
        [-o benchmarks/silhouette_bias]

One LM-O instance (`../shared/datasets/lmo_scene2_subset`, read in place; exit code 2 when it
is absent), set up as `examples/lmo_pose.py` does (crop 1.6× the projected box resampled to
`--size`², the crop's OpenCV intrinsics, the mesh decimated to `--faces` triangles, world in
object radii), but with a target that has no error at all: the exact hard coverage of the
same decimated mesh at the ground-truth pose. The pose is fitted from the ground truth
(`fitting.Rigid`, Levenberg–Marquardt, the example's silhouette loss: Cauchy 0.3, 3-level
pyramid) with the soft rasteriser at one σ per row (γ = 1e-2, `--steps` steps); any motion is
the soft silhouette's bias. SoftRas' coverage of a pixel is `1 − Π(1 − D_j)` over the faces
near it, each `D_j` a sigmoid of the distance, so the blurred silhouette is wider than the
hard one (by about 1–2·√σ in NDC) and the fit moves the object away to shrink it.

A last row fits from the example's perturbed start (10°/10 mm, seed 0) with σ annealed over
the example's schedule, no prior (`--no-start` skips it). Writes `silhouette_bias.json` and
`silhouette_bias.md` (atomically) into `-o`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import sys
import time

import numpy as np

EXAMPLES = pathlib.Path(__file__).resolve().parents[1] / "examples"
sys.path.insert(0, str(EXAMPLES))
import lmo_pose  # noqa: E402 (the example's set-up: data, crop, camera, mesh, errors)


def _floats(text: str) -> list[float]:
    values = [float(v) for v in text.split(",") if v.strip()]
    if not values or not all(v > 0 for v in values):
        raise ValueError(text)
    return values


def _write(path: pathlib.Path, text: str) -> None:
    import diffrast as dr

    with dr.atomic_path(path) as tmp:
        tmp.write_text(text)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.silhouette_bias",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--image", type=int, default=79)
    p.add_argument("--object", type=int, default=1)
    p.add_argument("--size", type=lmo_pose.positive_int, default=96)
    p.add_argument("--faces", type=lmo_pose.positive_int, default=1500)
    p.add_argument("--sigmas", type=_floats, default=[1e-3, 3e-4, 1e-4, 3e-5, 1e-5, 3e-6, 1e-6,
                                                       3e-7])
    p.add_argument("--steps", type=lmo_pose.positive_int, default=30)
    p.add_argument("--no-start", action="store_true",
                   help="skip the last row (the fit from the perturbed start)")
    p.add_argument("-o", "--output", default="benchmarks/silhouette_bias")
    args = p.parse_args(argv)
    import diffrast as dr
    import fitting as ft

    root = lmo_pose.DATA
    if not (root / "test" / "000002" / "scene_gt.json").is_file():
        print(f"silhouette_bias: no LM-O subset at {root} (see ../shared/datasets)",
              file=sys.stderr)
        return 2
    instances = lmo_pose.load_instances(root)
    rng = np.random.default_rng(0)  # the example's starts
    starts = [lmo_pose.perturb(i["R"], i["t"], rng) for i in instances]
    chosen = [(i, s) for i, s in zip(instances, starts, strict=True)
              if i["image"] == args.image and i["obj"] == args.object]
    if not chosen:
        print(f"silhouette_bias: no instance of object {args.object} with visib_fract >= 0.5 "
              f"in image {args.image}", file=sys.stderr)
        return 2
    inst, (R0, t0) = chosen[0]
    mesh, pts, diam = lmo_pose.load_object(root, args.object, args.faces)
    scale = diam / 2
    mesh = dataclasses.replace(mesh, vertices=mesh.vertices / scale)
    box = lmo_pose.crop_box(inst["K"], inst["R"], inst["t"],
                            np.asarray(mesh.vertices, np.float64) * scale)
    camera = lmo_pose.crop_camera(inst["K"], box, args.size, scale)
    truth = lmo_pose.model_matrix(inst["R"], inst["t"], scale).astype(np.float32)
    scene = dr.Scene(mesh, camera, (dr.AmbientLight(intensity=1.0),),
                     dr.Material(ka=1.0, kd=0.0, ks=0.0), model=truth)
    mask = (np.asarray(dr.render(scene, dr.RenderSettings(mode="hard", shading="flat")).alpha)
            > 0.5).astype(np.float32)
    target = ft.Target(np.zeros((args.size, args.size, 3), np.float32), mask=mask)
    loss = ft.LossConfig(rgb_weight=0.0, silhouette_weight=1.0, robust="cauchy",
                         robust_scale=0.3, pyramid_levels=3)
    solver = ft.solvers.LevenbergMarquardt(rtol=1e-6, atol=1e-8)

    def run(start, schedule):
        s0 = dataclasses.replace(scene, model=start.astype(np.float32))
        t = time.perf_counter()
        result = ft.fit(s0, [target], ft.Free(lambda s: s.model, ft.Rigid), solver,
                        settings=dr.RenderSettings(mode="soft", shading="flat",
                                                   sigma=schedule[0][0], gamma=1e-2),
                        loss=loss, schedule=schedule, patience=5, uncertainty=False,
                        progress=False, frame_every=0)
        M = np.asarray(result.scene.model, np.float64)
        R, tv = M[:3, :3], M[:3, 3] * scale
        rot, trans, add = lmo_pose.pose_errors(R, tv, inst["R"], inst["t"], pts, False)
        return {"depth_mm": float(tv[2] - inst["t"][2]), "rotation_deg": rot,
                "translation_mm": trans, "add_mm": add, "steps": result.steps,
                "stopped": result.stopped, "seconds": time.perf_counter() - t}

    rows = []
    print(f"image {args.image}, object {args.object} ({lmo_pose.NAMES.get(args.object, '?')}), "
          f"{len(mesh.faces)} faces, {args.size}², diameter {diam:.1f} mm; fit from the true "
          f"pose against its exact hard mask")
    for sigma in args.sigmas:
        row = {"sigma": sigma, "start": "truth", **run(truth, [(sigma, 1e-2, args.steps)])}
        rows.append(row)
        print(f"σ {sigma:7.1e}: depth {row['depth_mm']:+7.1f} mm (+ = too far), ADD "
              f"{row['add_mm']:6.1f} mm, rotation {row['rotation_deg']:5.2f}°  "
              f"({row['steps']} steps, {row['seconds']:.1f} s)", flush=True)
    if not args.no_start:
        start = lmo_pose.model_matrix(R0, t0, scale)
        schedule = [(s, 1e-2, 8) for s in lmo_pose.SIGMAS]
        row = {"sigma": list(lmo_pose.SIGMAS), "start": "perturbed (10°, 10 mm)",
               **run(start, schedule)}
        rows.append(row)
        print(f"from the 10°/10 mm start, σ {lmo_pose.SIGMAS[0]:g} → {lmo_pose.SIGMAS[-1]:g}: "
              f"depth {row['depth_mm']:+.1f} mm, ADD {row['add_mm']:.1f} mm, rotation "
              f"{row['rotation_deg']:.2f}°")
    out = pathlib.Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    setup = {"image": args.image, "object": args.object, "size": args.size,
             "faces": int(len(mesh.faces)), "diameter_mm": diam, "steps": args.steps}
    _write(out / "silhouette_bias.json", json.dumps({"setup": setup, "rows": rows}, indent=1))
    lines = [f"# Soft-silhouette depth bias (LM-O image {args.image}, object {args.object}, "
             f"{len(mesh.faces)} faces, {args.size}²)", "",
             "Fitted from the true pose against the exact hard mask of the same mesh "
             "(`python -m benchmarks.silhouette_bias`).", "",
             "| σ | depth error (mm, + = too far) | ADD (mm) | rotation (°) | steps |",
             "|---|---|---|---|---|"]
    for r in rows[:len(args.sigmas)]:
        lines.append(f"| {r['sigma']:.0e} | {r['depth_mm']:+.1f} | {r['add_mm']:.1f} | "
                     f"{r['rotation_deg']:.2f} | {r['steps']} |")
    for r in rows[len(args.sigmas):]:
        lines.append(f"| annealed {lmo_pose.SIGMAS[0]:g} → {lmo_pose.SIGMAS[-1]:g}, from "
                     f"10°/10 mm | {r['depth_mm']:+.1f} | {r['add_mm']:.1f} | "
                     f"{r['rotation_deg']:.2f} | {r['steps']} |")
    _write(out / "silhouette_bias.md", "\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
