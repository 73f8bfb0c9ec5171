"""`diffrast lights`: one light per photo of a fixed scene (photometric-stereo calibration).

    diffrast lights IMG [IMG ...] (--sphere CX,CY,R | --scene SCENE.toml) [--mask MASK.png]
        [--light directional|point] [--albedo uniform|pixel] [--specular blinn|phong|none]
        [--saturation-margin N] [--steps N] [--rounds N] [--rtol R] -o OUTDIR

The photos (8/16-bit PNGs, linear RGB, one per light, all the same size) see one object
from one camera. The geometry is either `--sphere CX,CY,R` — a sphere of radius R pixels
centred on image point (CX, CY) (column, row; pixel centres at integers, row 0 at the top)
under an orthographic camera in pixel units, the photometric-stereo frame (x right, y up, z
towards the camera) — or a scene file (its mesh, model and camera; its material's `ks` and
`shininess` start the fit). `--mask` (8/16-bit, > 0 = use) limits the pixels; saturated
pixels are excluded automatically. The fit is `fitting.fit_lights`: all photos in one
compiled program.

Outputs in OUTDIR, each written atomically, `lights.json` last: `light_directions.txt` and
`light_intensities.txt` (one row per photo, in the order given: DiLiGenT's format),
`lights.json` (files, directions, intensities, positions for point lights, the material,
residual RMS per photo, steps, converged, command line, time) and, with `--albedo pixel`,
`albedo.png` (16-bit, scaled to a maximum of 1). Exit codes as `diffrast fit`: 0 converged,
3 not converged, 2 usage errors, 1 an output could not be written.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

import diffrast as dr
import fitting as ft
from diffrast import cli as dcli
from diffrast import scene_file as sf
from diffrast.cli import PROG, UsageError, check_output_folder, int_at_least, positive_float

from .scenes import scene_from_spec

__all__ = ["add_lights_command", "add_lights_arguments", "run_lights"]

EXIT_NOT_CONVERGED = 3


def _sphere(text: str) -> tuple[float, float, float]:
    try:
        cx, cy, r = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected CX,CY,R (three numbers: centre column, row and radius in pixels); got "
            f"{text!r}") from None
    if not (np.isfinite([cx, cy, r]).all() and r > 0):
        raise argparse.ArgumentTypeError(f"need finite CX,CY and R > 0; got {text!r}")
    return cx, cy, r


def add_lights_arguments(p: argparse.ArgumentParser) -> None:
    """The options of `diffrast lights` (see the module docstring)."""
    p.add_argument("images", nargs="+", metavar="IMG", help="photos, one per light")
    geometry = p.add_mutually_exclusive_group(required=True)
    geometry.add_argument("--sphere", type=_sphere, metavar="CX,CY,R",
                          help="a sphere of radius R px centred on pixel (CX, CY), "
                               "orthographic")
    geometry.add_argument("--scene", metavar="SCENE.toml",
                          help="scene file: mesh, model and camera")
    p.add_argument("--mask", metavar="MASK", help="mask image (> 0 = use the pixel)")
    p.add_argument("--light", choices=ft.photoset.LIGHT_KINDS, default="directional",
                   help="light model (directional)")
    p.add_argument("--albedo", choices=ft.photoset.ALBEDO_KINDS, default="uniform",
                   help="shared albedo: one colour, or one per pixel (uniform)")
    p.add_argument("--specular", choices=("blinn", "phong", "none"), default="blinn",
                   help="specular term, none for Lambertian (blinn)")
    p.add_argument("--saturation-margin", type=int_at_least(0), default=1, metavar="N",
                   help="grow saturated regions by N pixels (1)")
    p.add_argument("--steps", type=int_at_least(1), default=100, metavar="N",
                   help="max Levenberg-Marquardt steps per round (100)")
    p.add_argument("--rounds", type=int_at_least(1), default=20, metavar="N",
                   help="alternation rounds with --albedo pixel (20)")
    p.add_argument("--rtol", type=positive_float, default=1e-5, metavar="R",
                   help="relative cost reduction that counts as converged (1e-5)")
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="output folder")


def _load(path: str, what: str) -> np.ndarray:
    try:
        return dr.load_image_levels(path)
    except (OSError, ValueError) as e:
        raise UsageError(f"{path}: cannot read {what}: {e}") from None


def _inputs(args):
    check_output_folder(Path(args.output))
    images = []
    for path in args.images:
        image = _load(path, "photo")
        if images and image.shape[:2] != images[0].shape[:2]:
            raise UsageError(f"{path}: photo is {image.shape[1]}x{image.shape[0]} but "
                             f"{args.images[0]} is {images[0].shape[1]}x{images[0].shape[0]}; "
                             f"all photos must have one size")
        if images and image.dtype != images[0].dtype:
            raise UsageError(f"{path}: photo is {image.dtype} but {args.images[0]} is "
                             f"{images[0].dtype}; give photos of one bit depth")
        images.append(image[..., :3])
    h, w = images[0].shape[:2]
    mask = None
    if args.mask:
        m = _load(args.mask, "mask")
        if m.shape[:2] != (h, w):
            raise UsageError(f"{args.mask}: mask is {m.shape[1]}x{m.shape[0]} but the photos "
                             f"are {w}x{h}")
        mask = m[..., 0] > 0
    settings = None
    if args.sphere:
        cx, cy, r = args.sphere
        camera = dr.OrthographicCamera.in_pixels(w, h, principal=(cx, cy),
                                                 depth=max(w, h, 2 * r))
        scene = dr.Scene(dr.icosphere(5, radius=r), camera,
                         (dr.DirectionalLight(direction=(0.0, 0.0, 1.0)),),
                         dr.Material(ks=0.1, shininess=30.0))
    else:
        spec = sf.load_scene_file(args.scene)
        scene, settings = scene_from_spec(spec)
        if (scene.camera.width, scene.camera.height) != (w, h):
            raise UsageError(f"{args.scene}: its camera renders {scene.camera.width}x"
                             f"{scene.camera.height} but the photos are {w}x{h}")
    return np.stack(images), mask, scene, settings


def _write_text(path: Path, rows: np.ndarray) -> None:
    with dr.atomic_path(path) as tmp:
        tmp.write_text("".join(" ".join(f"{v:.6f}" for v in row) + "\n" for row in rows))


def run_lights(args: argparse.Namespace) -> int:
    """`diffrast lights` (see the module docstring); returns the exit code."""
    start = time.perf_counter()
    try:
        images, mask, scene, settings = _inputs(args)
        photos = ft.PhotoSet.create(images, mask, saturation_margin=args.saturation_margin)
    except (UsageError, sf.SceneFileError) as e:
        dcli.print_error(str(e))
        return 2
    except ValueError as e:
        dcli.print_error(str(e))
        return 2
    specular = None if args.specular == "none" else args.specular
    print(f"fitting {len(images)} lights ({args.light}, {args.albedo} albedo, "
          f"{args.specular} specular) to {images.shape[2]}x{images.shape[1]} photos")
    try:
        fit = ft.fit_lights(scene, photos, light=args.light, albedo=args.albedo,
                            specular=specular, rounds=args.rounds, max_steps=args.steps,
                            rtol=args.rtol, settings=settings)
    except ValueError as e:
        dcli.print_error(str(e))
        return 2
    out = Path(args.output)
    data = {
        "files": list(args.images), "light": args.light, "albedo": args.albedo,
        "specular": args.specular,
        "directions": np.asarray(fit.directions).tolist(),
        "intensities": np.asarray(fit.intensities).tolist(),
        "positions": None if fit.positions is None else np.asarray(fit.positions).tolist(),
        "material": {"color": np.asarray(fit.material.color).tolist(),
                     "ks": float(fit.material.ks), "shininess": float(fit.material.shininess)},
        "rms": float(fit.rms), "photo_rms": np.asarray(fit.photo_rms).tolist(),
        "used_pixels": np.asarray(fit.used).astype(int).tolist(),
        "steps": fit.steps, "converged": fit.converged,
        "command_line": [PROG, *getattr(args, "argv", sys.argv[1:])],
        "command_wall_time_s": time.perf_counter() - start,
    }
    try:
        out.mkdir(parents=True, exist_ok=True)
        with dr.interrupt.shielded():
            _write_text(out / "light_directions.txt", np.asarray(fit.directions))
            _write_text(out / "light_intensities.txt", np.asarray(fit.intensities))
            if fit.albedo is not None:
                a = np.asarray(fit.albedo, np.float64)
                dr.save_image(out / "albedo.png",
                              np.round(65535 * a / max(a.max(), 1e-30)).astype(np.uint16))
            with dr.atomic_path(out / "lights.json") as tmp:
                tmp.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n")
    except OSError as e:
        dcli.print_error(f"cannot write to {out}: {e.strerror or e}")
        return 1
    print(f"{fit.steps} steps, converged={fit.converged}, residual RMS {float(fit.rms):.3g}; "
          f"material colour {[round(float(c), 3) for c in fit.material.color]}, "
          f"ks {float(fit.material.ks):.3g}, shininess {float(fit.material.shininess):.3g}; "
          f"{time.perf_counter() - start:.1f} s")
    print(f"wrote {out}/ (light_directions.txt, light_intensities.txt, lights.json"
          f"{', albedo.png' if fit.albedo is not None else ''})")
    if not fit.converged:
        dcli.print_error(f"the fit did not converge in {fit.steps} steps; the values reached "
                         f"are written, with \"converged\": false in lights.json")
        return EXIT_NOT_CONVERGED
    return 0


def add_lights_command(sub) -> None:
    """Add `lights` to a `diffrast.cli` subparsers object."""
    p = sub.add_parser("lights", help="fit one light per photo of a fixed object "
                                      "(photometric-stereo calibration)")
    dcli.add_common_flags(p)
    add_lights_arguments(p)
    p.set_defaults(func=run_lights)
