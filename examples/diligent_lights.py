"""Recover the 96 lights of DiLiGenT's "ball" from its real photos (photometric stereo's
light calibration), next to a least-squares Lambertian baseline given the true normals.

The geometry is the analytic sphere of the data set (centre and radius in pixels, from
`meta.json`) as an icosphere seen by an orthographic camera in pixel units; the material
(Blinn–Phong: colour, ks, shininess) is shared, each photo has its own light (direction and
RGB intensity). Saturated pixels (65535 in any channel, grown by one pixel) and pixels
outside `mask.png` are excluded. `fitting.fit_lights` solves all photos at once (one compiled
program). Errors: angle to `light_directions.txt`; intensities relative to
`light_intensities.txt` after one least-squares scale per channel.

    python examples/diligent_lights.py [--data ../shared/datasets/diligent_ball] [-o OUTDIR]
"""

from __future__ import annotations

import json
import pathlib
import sys
import time

import numpy as np

import diffrast as dr
import fitting as ft
from common import parse_args

DEFAULT_DATA = pathlib.Path(__file__).resolve().parents[1].parent / "shared" / "datasets" \
    / "diligent_ball"


def load(folder: pathlib.Path):
    """`(images [96 H W 3] uint16, mask [H W] bool, directions [96 3], intensities [96 3],
    normals [H W 3], meta)` of a DiLiGenT object folder."""
    names = (folder / "filenames.txt").read_text().split()
    images = np.stack([dr.load_image_levels(folder / "images" / n)[..., :3] for n in names])
    mask = dr.load_image_levels(folder / "mask.png")[..., 0] > 0
    meta = json.loads((folder / "meta.json").read_text())
    return (images, mask, np.loadtxt(folder / "light_directions.txt"),
            np.loadtxt(folder / "light_intensities.txt"), np.load(folder / "normal_gt.npy"),
            meta)


def sphere_scene(width: int, height: int, cx: float, cy: float, radius: float,
                 subdivisions: int = 5) -> dr.Scene:
    """An icosphere of `radius` pixels centred on image point `(cx, cy)`, orthographic."""
    camera = dr.OrthographicCamera.in_pixels(width, height, principal=(cx, cy))
    return dr.Scene(dr.icosphere(subdivisions, radius=radius), camera,
                    (dr.DirectionalLight(direction=(0.0, 0.0, 1.0)),),
                    dr.Material(ks=0.1, shininess=30.0))


def angles_deg(a, b) -> np.ndarray:
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    b = b / np.linalg.norm(b, axis=1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.sum(a * b, 1), -1, 1)))


def intensity_errors(fitted, true) -> np.ndarray:
    """`|s_c·I_jc − T_jc| / T_jc` with the least-squares scale `s_c` per channel."""
    fitted, true = np.asarray(fitted, np.float64), np.asarray(true, np.float64)
    s = np.sum(fitted * true, 0) / np.sum(fitted * fitted, 0)
    return np.abs(fitted * s - true) / true


def summary(name: str, dirs, ints, true_dirs, true_ints, seconds: float) -> dict:
    e = angles_deg(dirs, true_dirs)
    row = {"method": name, "mean_deg": float(e.mean()), "median_deg": float(np.median(e)),
           "max_deg": float(e.max()), "seconds": seconds}
    if ints is not None:
        rel = intensity_errors(ints, true_ints)
        row.update(intensity_mean=float(rel.mean()), intensity_max=float(rel.max()))
    return row


def main(argv=None) -> int:
    def extra(p):
        p.add_argument("--data", default=str(DEFAULT_DATA), help="DiLiGenT object folder")

    args = parse_args(__doc__, "examples-out/diligent_lights", argv, extra)
    folder = pathlib.Path(args.data)
    if not (folder / "filenames.txt").is_file():
        print(f"diligent_lights: no DiLiGenT data in {folder} (see ../shared/datasets)",
              file=sys.stderr)
        return 2
    start = time.perf_counter()
    images, mask, true_dirs, true_ints, normals, meta = load(folder)
    if args.quick:  # every 4th photo
        images, true_dirs, true_ints = images[::4], true_dirs[::4], true_ints[::4]
    sphere = meta["sphere_fit_from_normal_gt"]
    H, W = mask.shape
    scene = sphere_scene(W, H, sphere["cx_col"], sphere["cy_row"], sphere["radius_px"])
    photos = ft.PhotoSet.create(images, mask)
    loaded = time.perf_counter()
    fit = ft.fit_lights(scene, photos)
    seconds = time.perf_counter() - loaded

    # Baseline: per-photo least-squares Lambertian lights from the TRUE normals, same pixels.
    t0 = time.perf_counter()
    m = mask.ravel()
    w = np.asarray(photos.weights).reshape(len(images), -1)[:, m]
    linear = np.asarray(photos.images).reshape(len(images), -1, 3)[:, m]
    base_dirs, base_ints = ft.lambertian_lights(normals.reshape(-1, 3)[m], linear, w)
    base_seconds = time.perf_counter() - t0

    rows = [summary("diffrast fit_lights (Blinn-Phong, mesh sphere)", fit.directions,
                    fit.intensities, true_dirs, true_ints, seconds),
            summary("least-squares Lambertian, true normals", base_dirs, base_ints,
                    true_dirs, true_ints, base_seconds)]
    print(f"DiLiGenT ball: {len(images)} photos {W}x{H}; fit {fit.steps} steps, "
          f"converged={fit.converged}, residual RMS {float(fit.rms):.2e}; material "
          f"colour {[round(float(c), 3) for c in fit.material.color]}, "
          f"ks {float(fit.material.ks):.3g}, shininess {float(fit.material.shininess):.3g}")
    print(f"{'method':<48}{'mean°':>7}{'median°':>9}{'max°':>7}{'I mean':>8}{'I max':>8}"
          f"{'s':>7}")
    for r in rows:
        print(f"{r['method']:<48}{r['mean_deg']:>7.3f}{r['median_deg']:>9.3f}"
              f"{r['max_deg']:>7.3f}{100 * r['intensity_mean']:>7.2f}%"
              f"{100 * r['intensity_max']:>7.2f}%{r['seconds']:>7.1f}")
    out = pathlib.Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    with dr.atomic_path(out / "lights.json") as tmp:
        tmp.write_text(json.dumps({
            "rows": rows, "photos": len(images), "steps": fit.steps,
            "converged": fit.converged, "rms": float(fit.rms),
            "directions": np.asarray(fit.directions).tolist(),
            "intensities": np.asarray(fit.intensities).tolist(),
            "total_seconds": time.perf_counter() - start}, indent=2) + "\n")
    print(f"total {time.perf_counter() - start:.1f} s; wrote {out / 'lights.json'}")
    return 0 if fit.converged else 3


if __name__ == "__main__":
    sys.exit(main())
