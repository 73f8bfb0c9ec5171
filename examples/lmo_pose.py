"""Refine 6D poses on real photos: LM-O (Linemod-Occluded), from GT perturbed by 10° and 10 mm.

For every object instance with `visib_fract >= 0.5` in `../shared/datasets/lmo_scene2_subset`
the ground-truth pose is rotated by 10° about a random axis and moved by 10 mm in a random
direction (fixed seed), and the pose is fitted back from the photo alone:

1. **Crop** a square around the *initial* pose's projected mesh (1.6× its box), resampled to
   `--size`² pixels; its OpenCV intrinsics follow from the crop (`crop_camera`). The scanned
   mesh is decimated to `--faces` triangles (quadric error metric): only its silhouette is
   used, and a 96² crop does not resolve 11,000 triangles.
2. **Region target** (no masks in the data; the other objects occlude). From the photo, a
   colour model of the object (pixels inside the initial silhouette, eroded by `--inner`) and
   of its surroundings (a ring `--ring0`…`--ring1` px outside it) gives every pixel a
   foreground probability `P_f = h_f / (h_f + h_b)` (RGB histograms, as in PWP3D / RBOT). The
   fit matches the soft silhouette `alpha` to `P_f` (silhouette residuals, Cauchy-robust, so
   occluders and background look-alikes count as outliers).
3. **Fit**: Levenberg–Marquardt on SE(3) (`fitting.Rigid`) over a 3-level pyramid, the soft
   rasteriser annealed σ = 3e-4 → 1e-6 (`SIGMAS`: SoftRas silhouettes are dilated by about
   1–2·√σ, so a fit that stops at σ = 3e-4 sits ~50 mm too far even against a perfect mask);
   then the colour models are re-estimated at the fitted pose and the fit repeated from
   σ = 1e-4 (`--rounds`).
4. **Prior** (MAP): the start's own uncertainty as a Gaussian prior on the pose
   (`fitting.Prior`, centred on the start in every round): 10°/√3 per rotation coordinate and
   10 mm/√3 per translation coordinate, in units of the image residuals' noise
   `--prior-noise` (3; 0 turns the prior off). A silhouette barely sees depth, and without
   the prior the fitted depth scatters by ~20 mm (ADD success 54 % of all 167 instances,
   below the start's 82 %). The noise level was chosen among 0.3 / 1 / 3 on the 25
   instances of frames 649, 750, 909 and 1038 (72 / 84 / 96 % ADD success there; 56 %
   without the prior).

Reported per instance and overall: rotation / translation errors before and after, and
ADD (ADD-S for the symmetric eggbox and glue) against 10 % of the object diameter, for the
full fit and for its rotation and line of sight with the start's depth (a monocular
silhouette barely sees depth: 1 px of apparent size is ~2 % of the distance, 20 mm at 1 m).

    python examples/lmo_pose.py [--quick] [--objects 1,5] [--frames 3,47] [--size 96]
                                [--steps 8] [--rounds 2] [--prior-noise 3] [--limit N]
                                [-o examples-out/lmo_pose]

Writes `results.json` (every instance, rewritten after each) and prints a table. Exit code 0
when it ran, 2 for bad arguments or missing data. Needs the `test` extra (scipy for ADD-S,
fast-simplification for the decimation): `pip install -e ".[test]"`.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import sys
import time

import numpy as np

import diffrast as dr
import fitting as ft

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from common import parse_args

DATA = pathlib.Path(__file__).resolve().parents[2] / "shared" / "datasets" / "lmo_scene2_subset"
SYMMETRIC = (10, 11)  # eggbox, glue (BOP's models_info lists symmetries for them)
NAMES = {1: "ape", 5: "can", 6: "cat", 8: "driller", 9: "duck", 10: "eggbox", 11: "glue",
         12: "holepuncher"}
BINS = 16  # per colour channel
DEGREES, MM = 10.0, 10.0  # the start's perturbation
SIGMAS = (3e-4, 1e-4, 3e-5, 1e-5, 3e-6, 1e-6)  # the σ schedule (with a 3-level pyramid)


# ---------------------------------------------------------------- data


def load_instances(root: pathlib.Path, min_visib: float = 0.5):
    """Every `(image_id, obj_id, R, t, visib_fract)` with `visib_fract >= min_visib`."""
    scene = root / "test" / "000002"
    gt = json.loads((scene / "scene_gt.json").read_text())
    info = json.loads((scene / "scene_gt_info.json").read_text())
    cams = json.loads((scene / "scene_camera.json").read_text())
    out = []
    for image_id in sorted(gt, key=int):
        K = np.asarray(cams[image_id]["cam_K"], np.float64).reshape(3, 3)
        for g, i in zip(gt[image_id], info[image_id]):
            if i["visib_fract"] >= min_visib:
                out.append({"image": int(image_id), "obj": int(g["obj_id"]), "K": K,
                            "R": np.asarray(g["cam_R_m2c"], np.float64).reshape(3, 3),
                            "t": np.asarray(g["cam_t_m2c"], np.float64),
                            "visib": float(i["visib_fract"])})
    return out


def load_object(root: pathlib.Path, obj: int, faces: int):
    """The scanned mesh decimated to `faces` triangles (quadric error metric, through trimesh
    and fast-simplification; mm), the evaluation points and the diameter."""
    import trimesh

    full = trimesh.load(root / "models" / f"obj_{obj:06d}.ply", process=False)
    small = full.simplify_quadric_decimation(face_count=min(faces, len(full.faces)))
    mesh = dr.Mesh(np.asarray(small.vertices, np.float32), np.asarray(small.faces))
    pts = np.asarray(trimesh.load(root / "models_eval" / f"obj_{obj:06d}.ply",
                                  process=False).vertices, np.float64)
    info = json.loads((root / "models" / "models_info.json").read_text())[str(obj)]
    return mesh, pts, float(info["diameter"])


# ---------------------------------------------------------------- geometry


def perturb(R, t, rng, degrees=DEGREES, mm=MM):
    """GT rotated by `degrees` about a random axis (in the camera frame, about the object's
    centre) and moved by `mm` in a random direction."""
    axis, shift = rng.normal(size=3), rng.normal(size=3)
    from scipy.spatial.transform import Rotation

    turn = Rotation.from_rotvec(np.radians(degrees) * axis / np.linalg.norm(axis)).as_matrix()
    return turn @ R, t + mm * shift / np.linalg.norm(shift)


def pose_errors(R, t, R_gt, t_gt, pts, symmetric: bool):
    """Rotation error (degrees), translation error (mm), ADD or ADD-S (mm)."""
    pose, true = np.eye(4), np.eye(4)
    pose[:3, :3], pose[:3, 3], true[:3, :3], true[:3, 3] = R, t, R_gt, t_gt
    degrees, distance = ft.synthetic.pose_error(pose, true)
    a = pts @ R.T + t
    b = pts @ R_gt.T + t_gt
    if symmetric:
        from scipy.spatial import cKDTree

        add = float(np.mean(cKDTree(b).query(a)[0]))
    else:
        add = float(np.mean(np.linalg.norm(a - b, axis=1)))
    return degrees, distance, add


def project(K, R, t, pts):
    cam = pts @ R.T + t
    return (cam[:, :2] / cam[:, 2:3]) @ K[:2, :2].T + K[:2, 2]


def crop_box(K, R, t, vertices, grow: float = 1.6, min_side: float = 48.0):
    """Square crop `(x0, y0, side)` in image pixels (pixel centres at integers) around the
    projected vertices."""
    uv = project(K, R, t, vertices)
    lo, hi = uv.min(0), uv.max(0)
    centre, side = (lo + hi) / 2, max(float((hi - lo).max()) * grow, min_side)
    x0, y0 = centre - side / 2
    return float(x0), float(y0), side


def crop_camera(K, box, size: int, scale: float):
    """Intrinsics of the crop resampled to `size`², for a world in units of `scale` mm.

    A crop pixel `(i, j)` samples the image at `x0 + (j + 0.5)·s − 0.5`, `s = side/size`, so
    `u' = (u − x0 + 0.5)/s − 0.5`: `f' = f/s`, `c' = (c − x0 + 0.5)/s − 0.5`."""
    x0, y0, side = box
    s = side / size
    Kc = np.array([[K[0, 0] / s, K[0, 1] / s, (K[0, 2] - x0 + 0.5) / s - 0.5],
                   [0, K[1, 1] / s, (K[1, 2] - y0 + 0.5) / s - 0.5],
                   [0, 0, 1]])
    return dr.OpenCVCamera.from_K(Kc.astype(np.float32), np.eye(3, dtype=np.float32),
                                  np.zeros(3, np.float32), width=size, height=size,
                                  near=0.05, far=200.0)


def resample(image, box, size: int):
    """Box-filtered bilinear resampling of `image` `[H W C]` at the crop's pixel centres."""
    x0, y0, side = box
    s = side / size
    img = image.astype(np.float64)
    if s > 1:  # average over the source footprint first: a centred box of width exactly s
        from scipy.ndimage import correlate1d

        x = np.arange(-int(np.ceil(s / 2)), int(np.ceil(s / 2)) + 1)
        ker = np.clip(np.minimum(x + 0.5, s / 2) - np.maximum(x - 0.5, -s / 2), 0, None)
        for axis in (0, 1):
            img = correlate1d(img, ker / ker.sum(), axis=axis, mode="nearest")
    c = x0 + (np.arange(size) + 0.5) * s - 0.5
    r = y0 + (np.arange(size) + 0.5) * s - 0.5
    H, W = img.shape[:2]
    cc, rr = np.clip(c, 0, W - 1), np.clip(r, 0, H - 1)
    c0, r0 = np.floor(cc).astype(int), np.floor(rr).astype(int)
    c1, r1 = np.minimum(c0 + 1, W - 1), np.minimum(r0 + 1, H - 1)
    fc, fr = (cc - c0)[None, :, None], (rr - r0)[:, None, None]
    top = img[r0][:, c0] * (1 - fc) + img[r0][:, c1] * fc
    bot = img[r1][:, c0] * (1 - fc) + img[r1][:, c1] * fc
    return top * (1 - fr) + bot * fr


# ---------------------------------------------------------------- region model


def _dilate(mask, r: int):
    """`mask` grown by `r` px (4-neighbourhood, outside the image counts as False)."""
    from scipy.ndimage import binary_dilation

    return binary_dilation(mask, iterations=r) if r > 0 else mask.copy()


def foreground_probability(rgb, silhouette, inner: int, ring: tuple[int, int]):
    """`P_f` per pixel from RGB histograms (`BINS`³, one count of prior per bin) of the
    pixels inside `silhouette` eroded by `inner` px and of a ring `ring = (r0, r1)` px
    outside it (PWP3D's posterior with equal priors)."""
    inside = ~_dilate(~silhouette, inner)
    if inside.sum() < 20:
        inside = silhouette
    outside = _dilate(silhouette, ring[1]) & ~_dilate(silhouette, ring[0])
    q = np.clip((rgb * BINS).astype(int), 0, BINS - 1)
    code = (q[..., 0] * BINS + q[..., 1]) * BINS + q[..., 2]
    hf = np.bincount(code[inside], minlength=BINS ** 3) + 1.0
    hb = np.bincount(code[outside], minlength=BINS ** 3) + 1.0
    hf, hb = hf / hf.sum(), hb / hb.sum()
    return (hf / (hf + hb))[code]


# ---------------------------------------------------------------- fit


def model_matrix(R, t, scale):
    M = np.eye(4)
    M[:3, :3], M[:3, 3] = R, t / scale
    return M


def refine(mesh, inst, R0, t0, photo, args, scale):
    """Fit the pose of one instance; returns `(R, t, info)`."""
    box = crop_box(inst["K"], R0, t0, np.asarray(mesh.vertices, np.float64) * scale)
    camera = crop_camera(inst["K"], box, args.size, scale)
    crop = resample(photo, box, args.size) / 255.0
    lights = (dr.AmbientLight(intensity=1.0),)
    scene = dr.Scene(mesh, camera, lights, dr.Material(ka=1.0, kd=0.0, ks=0.0),
                     model=model_matrix(R0, t0, scale).astype(np.float32))
    hard = dr.RenderSettings(mode="hard", shading="flat")
    soft = dr.RenderSettings(mode="soft", shading="flat", sigma=SIGMAS[0], gamma=1e-2)
    loss = ft.LossConfig(rgb_weight=0.0, silhouette_weight=1.0, robust="cauchy",
                         robust_scale=0.3, pyramid_levels=3)
    prior = None
    if args.prior_noise > 0:
        # The start's own uncertainty as a Gaussian prior (MAP): 10° about a random axis and
        # 10 mm in a random direction are about 10/√3 per coordinate; in units of the image
        # residuals' noise (`--prior-noise`), centred on the start in every round.
        sigma = np.r_[np.full(3, np.radians(DEGREES) / np.sqrt(3)),
                      np.full(3, MM / np.sqrt(3) / scale)] / args.prior_noise
        prior = ft.Prior(sigma, mean=np.asarray(scene.model))
    free = ft.Free(lambda s: s.model, ft.Rigid, prior=prior)
    steps, stopped, converged = 0, [], False
    for k in range(args.rounds):
        # The first round anneals σ from 3e-4 (a blur √σ of ~0.8 px at 96², the pyramid
        # gives the reach) down to 1e-6 (~0.05 px): SoftRas silhouettes are dilated by about
        # 1-2·√σ, and stopping at 3e-4 leaves the depth ~50 mm off even against a perfect
        # mask. Later rounds refine from σ = 1e-4.
        schedule = [(s, 1e-2, args.steps) for s in (SIGMAS if k == 0 else SIGMAS[1:])]
        sil = np.asarray(dr.render(scene, hard).alpha) > 0.5
        pf = foreground_probability(crop, sil, inner=args.inner, ring=(args.ring0, args.ring1))
        target = ft.Target(crop.astype(np.float32), mask=pf.astype(np.float32))
        result = ft.fit(scene, [target], free,
                        ft.solvers.LevenbergMarquardt(rtol=1e-5, atol=1e-7),
                        settings=soft, loss=loss, schedule=schedule, patience=3,
                        uncertainty=False, progress=False, frame_every=0)
        scene = result.scene
        steps += result.steps
        stopped.append(result.stopped)
        converged = result.converged
    M = np.asarray(scene.model, np.float64)
    return M[:3, :3], M[:3, 3] * scale, {"steps": steps, "stopped": stopped,
                                         "converged": converged, "box": box}


def id_list(text: str) -> set[int]:
    """`"1,5"` -> `{1, 5}` (argparse turns a ValueError into a one-line usage error)."""
    return {int(v) for v in text.split(",") if v.strip()}


def positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise ValueError(text)
    return value


def count(text: str) -> int:
    value = int(text)
    if value < 0:
        raise ValueError(text)
    return value


def nonnegative(text: str) -> float:
    value = float(text)
    if not value >= 0 or value == float("inf"):
        raise ValueError(text)
    return value


def _write(out: pathlib.Path, data) -> None:
    """`results.json` in `out`, atomically (after every instance: a killed run keeps what
    it measured)."""
    out.mkdir(parents=True, exist_ok=True)
    with dr.atomic_path(out / "results.json") as tmp:
        tmp.write_text(json.dumps(data, indent=1))


def _summary(rows, args, seconds: float) -> dict:
    n = len(rows)
    asym = [r for r in rows if not r["symmetric"]] or rows
    return {
        "instances": n, "seconds": seconds, "size": args.size, "steps": args.steps,
        "rounds": args.rounds, "faces": args.faces, "seed": args.seed,
        "prior_noise": args.prior_noise,
        "add_success_before": sum(r["success"][0] for r in rows) / n,
        "add_success_after": sum(r["success"][1] for r in rows) / n,
        "add_success_depth_kept": sum(r["depth_kept"]["success"] for r in rows) / n,
        "converged": sum(r["converged"] for r in rows),
        # rotation errors of the symmetric eggbox and glue are not meaningful (ADD-S is)
        "rot_deg_median_asymmetric": [float(np.median([r["rot_deg"][k] for r in asym]))
                                      for k in (0, 1)],
        "trans_mm_median": [float(np.median([r["trans_mm"][k] for r in rows])) for k in (0, 1)],
        "per_object": {NAMES[o]: {
            "instances": sum(r["obj"] == o for r in rows),
            "success_before": float(np.mean([r["success"][0] for r in rows if r["obj"] == o])),
            "success_after": float(np.mean([r["success"][1] for r in rows if r["obj"] == o])),
            "success_depth_kept": float(np.mean([r["depth_kept"]["success"] for r in rows
                                                 if r["obj"] == o]))}
            for o in sorted({r["obj"] for r in rows})}}


def main(argv=None) -> int:
    def extra(p):
        p.add_argument("--data", default=str(DATA), help="the LM-O subset folder")
        p.add_argument("--objects", type=id_list, default=set(),
                       help="object ids, e.g. 1,5 (default: all)")
        p.add_argument("--frames", type=id_list, default=set(),
                       help="image ids, e.g. 3,47 (default: all)")
        p.add_argument("--size", type=positive_int, default=96, help="crop size in pixels (96)")
        p.add_argument("--steps", type=positive_int, default=8, help="LM steps per σ stage (8)")
        p.add_argument("--rounds", type=positive_int, default=2, help="colour-model rounds (2)")
        p.add_argument("--faces", type=positive_int, default=1500,
                       help="decimated mesh size (1500)")
        p.add_argument("--inner", type=count, default=1, help="erosion of the object's colour "
                       "sample, px (1)")
        p.add_argument("--ring0", type=count, default=2, help="background ring from, px (2)")
        p.add_argument("--ring1", type=positive_int, default=16, help="background ring to, px (16)")
        p.add_argument("--prior-noise", type=nonnegative, default=3.0,
                       help="MAP: a Gaussian prior centred on the start with the "
                       "perturbation's size, relative to this image-residual noise (0: none)")
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--limit", type=count, default=0,
                       help="at most this many instances (0: all)")

    args = parse_args(__doc__, "examples-out/lmo_pose", argv, extra)
    root = pathlib.Path(args.data)
    if not (root / "test" / "000002" / "scene_gt.json").is_file():
        print(f"lmo_pose: no LM-O subset at {root} (see ../shared/datasets)", file=sys.stderr)
        return 2
    if args.quick:
        args.size, args.steps, args.rounds = 64, 6, 1
    import imageio.v3 as iio

    instances = load_instances(root)
    rng = np.random.default_rng(args.seed)  # one start per instance, whatever is selected
    starts = [perturb(i["R"], i["t"], rng) for i in instances]
    chosen = list(zip(instances, starts))
    if args.objects:
        chosen = [c for c in chosen if c[0]["obj"] in args.objects]
    if args.frames:
        chosen = [c for c in chosen if c[0]["image"] in args.frames]
    if args.limit:
        chosen = chosen[:args.limit]
    objects, rows = {}, []
    out = pathlib.Path(args.output)
    t_all = time.perf_counter()
    for inst, (R0, t0) in chosen:
        if inst["obj"] not in objects:
            mesh, pts, diam = load_object(root, inst["obj"], args.faces)
            scale = diam / 2  # world units of one object radius: rotation and translation
            mesh = dataclasses.replace(mesh, vertices=mesh.vertices / scale)  # comparable
            objects[inst["obj"]] = (mesh, pts, diam, scale)
        mesh, pts, diam, scale = objects[inst["obj"]]
        photo = iio.imread(root / "test" / "000002" / "rgb" / f"{inst['image']:06d}.png")
        sym = inst["obj"] in SYMMETRIC
        t = time.perf_counter()
        R, tv, info = refine(mesh, inst, R0, t0, photo[..., :3], args, scale)
        e0 = pose_errors(R0, t0, inst["R"], inst["t"], pts, sym)
        e1 = pose_errors(R, tv, inst["R"], inst["t"], pts, sym)
        # The depth is the least observed coordinate of a monocular silhouette: the fitted
        # rotation and line of sight with the start's depth, reported beside the full fit.
        e2 = pose_errors(R, tv * (t0[2] / tv[2]), inst["R"], inst["t"], pts, sym)
        row = dict(image=inst["image"], obj=inst["obj"], name=NAMES[inst["obj"]],
                   visib=inst["visib"], diameter=diam, symmetric=sym,
                   rot_deg=[e0[0], e1[0]], trans_mm=[e0[1], e1[1]], add_mm=[e0[2], e1[2]],
                   success=[e0[2] < 0.1 * diam, e1[2] < 0.1 * diam],
                   depth_kept={"trans_mm": e2[1], "add_mm": e2[2], "success": e2[2] < 0.1 * diam},
                   depth_mm=[t0[2] - inst["t"][2], tv[2] - inst["t"][2]],  # signed, + = too far
                   R=[R0.tolist(), R.tolist()], t_mm=[t0.tolist(), tv.tolist()],
                   seconds=time.perf_counter() - t, **info)
        rows.append(row)
        _write(out, {"summary": _summary(rows, args, time.perf_counter() - t_all),
                     "instances": rows})
        print(f"{inst['image']:5d} {NAMES[inst['obj']]:>11s} visib {inst['visib']:.2f}  "
              f"rot {e0[0]:5.1f} -> {e1[0]:5.1f} deg  trans {e0[1]:5.1f} -> {e1[1]:5.1f} mm  "
              f"ADD{'-S' if sym else ''} {e0[2]:6.1f} -> {e1[2]:6.1f} mm "
              f"({'ok' if row['success'][1] else '--'}; start's depth {e2[2]:6.1f} mm "
              f"{'ok' if row['depth_kept']['success'] else '--'})  {row['seconds']:.1f} s",
              flush=True)
    n = len(rows)
    if n == 0:
        print("lmo_pose: no instance selected", file=sys.stderr)
        return 2
    summary = _summary(rows, args, time.perf_counter() - t_all)
    _write(out, {"summary": summary, "instances": rows})
    print(f"\n{n} instances: ADD(-S) < 10 % of the diameter "
          f"{100 * summary['add_success_before']:.0f} % -> "
          f"{100 * summary['add_success_after']:.0f} % "
          f"({100 * summary['add_success_depth_kept']:.0f} % with the start's depth); median "
          f"rotation error (asymmetric objects) {summary['rot_deg_median_asymmetric'][0]:.1f} "
          f"-> {summary['rot_deg_median_asymmetric'][1]:.1f} deg, translation "
          f"{summary['trans_mm_median'][0]:.1f} -> {summary['trans_mm_median'][1]:.1f} mm "
          f"({summary['seconds']:.0f} s); {summary['converged']} of {n} fits converged (the "
          f"others: `stopped` per instance in results.json; mostly the step limit, --steps)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
