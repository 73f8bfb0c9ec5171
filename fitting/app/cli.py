"""The `diffrast` command: the renderer's `render` (`diffrast.cli`) plus `fit`, `demo` and
`lights` (`fitting.app.lights`).

This is the application layer's entry point (the `diffrast` console script and
`python -m fitting.app`): it adds the fitting commands to diffrast's parser and error
handling (`diffrast.cli.main(argv, commands=...)`), so the renderer never imports fitting.

`diffrast fit SCENE.toml --target IMG [--target IMG …] [--camera CAMERA.toml …]
--free pose,light,material [--solver lm|gn|dogleg|bfgs|adam] [--steps N] [--seed S]
[--starts K [--keep K2[,K2…]] [--keep-first] [--start-scale F[,F…]] [--start-steps N[,N…]]
[--rotation-starts]] [--patience N]
[--min-improvement F] [--rtol R] [--atol A] [--mode auto|hard|soft] [--sigma S] [--gamma G]
[--pyramid L] [--robust l2|huber|cauchy] [--silhouette-weight W] [--fade]
[--prior-pose DEG,UNITS --noise S] [--display-exposure E|auto] [--display-gamma G] -o OUTDIR`

The scene file is the initial guess. Each `--target` is an 8/16-bit PNG or JPEG, RGB or RGBA
(alpha = mask, which adds silhouette residuals of weight `--silhouette-weight`); with
`--camera`, the k-th file's `[camera]` table is the k-th target's camera (default: the
scene's camera for all; only the scene's camera can be free). `--free` names (see
`fitting.app.free`) become `fitting.Free` selections once; the fit is `fitting.fit`. `--mode
auto` fits in soft mode when the pose or the camera is free (silhouettes need it), in the
scene's own mode otherwise. `--starts K` runs K starts (the initial guess and K−1 random
perturbations from `--seed`) together, spread over every visible device
(`fitting.driver.run_batch`; one after another on each), and keeps the best; `--keep K2`
carries the K2 best through the whole fit and keeps the lowest final loss (`fit(keep=...)`),
`--keep-first` the scene file's own start too (`fit(keep_first=True)`);
`--start-scale F` runs the starts' first steps on images F times smaller (`fit(start_scale=...)`;
F must divide every target's width and height), `--start-steps N` makes them N steps (10).
Lists give rounds (`fit`'s rounds, one value per round): `--start-steps 6,6 --start-scale 4,2
--keep 24,3` runs every start 6 steps at a quarter of the size, the 24 best 6 more at half,
and the 3 best through the whole fit. `--rotation-starts` makes the K starts the
free pose rotated evenly over SO(3) about the object's origin, the first the scene file's
pose (`fitting.starts.pose_starts`; 240 leave every rotation within 38° of one), instead of
random perturbations: for a pose whose rotation may be anything.

Prior (MAP): `--prior-pose DEG,UNITS --noise S` adds a Gaussian prior on the free pose,
centred on the scene file's pose (`fitting.Prior` on the `Rigid` leaf): `DEG` the standard
deviation of each rotation-vector coordinate in degrees, `UNITS` that of each translation
coordinate in scene units, and `S` the standard deviation of the targets' noise in colour
units ([0, 1]), which weighs the prior against the image residuals (the prior residuals are
`deviation / (σ / S)`). What a tracker's prediction or a detector's pose with a known
uncertainty gives; on real photos a silhouette barely constrains depth, and the prior keeps
it (`examples/lmo_pose.py`). `--free pose.rotation` / `pose.translation` use the one
matching value.

Silhouettes: `--fade` compares the render's colours faded to the background where its
coverage is below 1/2 (`fitting.LossConfig(fade=True)`). In soft mode a pixel otherwise takes
the colour of its last, nearly transparent candidate until that candidate leaves the cut-off
radius, then jumps to the background: jumps of the loss in the pose that stall pose fits
(fading raised one LM start's success from 30° on the decimated LM-O cat from 28 to 56 %,
`benchmarks/pose_success`).
Use it when the target shows the scene's background around the object (a photo on that
background, a hard render); a soft-rendered target must be faded the same way, hence off by
default.

Stopping: at most `--steps`; the solver's Cauchy test with `--rtol`/`--atol` (`converged`);
`--patience` steps without a relative improvement of `--min-improvement`, or a loss below
1e-10 of the first, the rounding floor (`plateau`).
Report images: `--display-exposure`/`--display-gamma` map `comparison.png` and
`progress.gif` only (default 1/1 for 8-bit targets, `auto`/2.2 when a target is 16-bit,
usually linear data; see `fitting.app.outputs`). Warnings (`diffrast: warning: …` on
stderr, and `warnings` in `result.json`): parameters the targets do not determine
separately, residuals far from independent noise (standard errors likely too small, by the
factor given), start values moved off 0/1 (`fitting.uncertainty`, `fitting.FitWarning`).

Defaults that fight a Lambertian set-up (`DEFAULTS_NOTE`, also in `diffrast fit --help`):
the scene file's defaults are a Phong scene, so a matte object under one light needs

* no ambient light: the default `[[light]]` list has an ambient light (0.2; 0.25 in the
  built-in scene) and `ka = 0.1`, which add `ka·I_a·C` everywhere; give your own `[[light]]`
  list or `ka = 0`;
* `ks = 0`: the default `ks = 0.4`, `shininess = 32` add highlights a matte photo does not
  have. A freed coefficient cannot start at exactly 0 (an error says so): keep `ks` fixed
  at 0 and free `material.kd` (and colours, lights) by name instead of the `material` group,
  which frees `ka`, `kd`, `ks` and `shininess`;
* one scale: without specular and ambient terms, `kd`, the material colour and a light's
  intensity (or colour) only enter as a product, so free one of them (the fit warns
  otherwise, `fitting.IdentifiabilityWarning`);
* `--silhouette-weight 0` when an RGBA target's alpha is only a region of interest: by
  default (0.1) the alpha also adds silhouette residuals `alpha − mask`;
* a point light at (2, 2, 2) (built-in scene: (3, 4, 3)) with no attenuation; use a
  `directional` light for distant illumination.

Outputs: see `fitting.app.outputs`. Return codes: 0 a converged fit, 3 a fit that did not
converge, 130 interrupted, 1 an output could not be written, 2 a usage error (invalid scene
or camera file, unreadable target, a target whose size differs from its camera, an unknown
free parameter, a free coefficient on a bound of its range).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import math
import sys
import time
import tomllib
import warnings
from pathlib import Path
from collections.abc import Sequence

import numpy as np

import diffrast as dr
import fitting as ft
from diffrast import cli as dcli
from diffrast import scene_file as sf
from diffrast.cli import PROG, UsageError, check_output_folder, int_at_least, positive_float

from .free import parse_free
from .lights import add_lights_command
from .multistart import add_multistart_arguments, check_multistart, round_options
from .scenes import camera_from_spec, scene_from_spec

__all__ = ["add_fit_command", "add_demo_command", "add_fit_arguments", "add_demo_arguments",
           "run_fit", "run_demo", "main", "run", "COMMANDS"]

_error = dcli.print_error


def add_fit_arguments(p: argparse.ArgumentParser) -> None:
    """The options of `diffrast fit` (see the module docstring)."""
    p.add_argument("scene", metavar="SCENE.toml", help="scene file: the initial guess")
    p.add_argument("--target", action="append", required=True, metavar="IMG",
                   help="target image (PNG/JPEG, RGB or RGBA = with mask); repeat for views")
    p.add_argument("--camera", action="append", default=[], metavar="CAMERA.toml",
                   help="camera of the k-th target: a TOML file with a [camera] table")
    p.add_argument("--free", required=True, metavar="NAMES",
                   help="free parameters: groups pose, camera, light, material, colors, "
                        "texture or names such as light[1].position, light[1].color, "
                        "material.ks, camera.eye, camera.fov_y")
    p.add_argument("--solver", choices=ft.SOLVERS, default="lm", help="default: lm")
    p.add_argument("--steps", type=int_at_least(1), default=50, metavar="N", help="max steps (50)")
    p.add_argument("--patience", type=int_at_least(1), default=10, metavar="N",
                   help="stop (\"plateau\") after N steps without a relative loss "
                        "improvement of --min-improvement (10)")
    p.add_argument("--min-improvement", type=_fraction, default=1e-5, metavar="F",
                   help="relative loss decrease that counts as progress for --patience, "
                        "in (0, 1) (1e-5)")
    p.add_argument("--rtol", type=positive_float, default=1e-6, metavar="R",
                   help="the solver's relative Cauchy tolerance on the step and the change "
                        "of the loss (1e-6); larger stops sooner (\"converged\")")
    p.add_argument("--atol", type=positive_float, default=1e-8, metavar="A",
                   help="the solver's absolute Cauchy tolerance (1e-8)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="seed of --starts (0)")
    add_multistart_arguments(p)
    p.add_argument("--mode", choices=("auto", "hard", "soft"), default="auto",
                   help="render mode while fitting (auto: soft when pose/camera is free)")
    p.add_argument("--sigma", type=positive_float, metavar="S",
                   help="soft σ (default: the scene's)")
    p.add_argument("--gamma", type=positive_float, metavar="G",
                   help="soft γ (default: the scene's)")
    p.add_argument("--pyramid", type=int_at_least(1), default=1, metavar="L",
                   help="Gaussian pyramid levels of the colour residuals (1)")
    p.add_argument("--robust", choices=("l2", "huber", "cauchy"), default="l2",
                   help="residual loss (l2)")
    p.add_argument("--silhouette-weight", type=_non_negative, default=0.1, metavar="W",
                   help="weight of the silhouette residuals (alpha - mask) of RGBA targets, "
                        ">= 0; 0 uses the alpha channel as a mask only (0.1)")
    p.add_argument("--fade", action="store_true",
                   help="compare the render's colours faded to the background where its "
                        "coverage is below 1/2 (continuous soft silhouettes; the target must "
                        "show the background there)")
    p.add_argument("--prior-pose", type=_prior_pose, default=None, metavar="DEG,UNITS",
                   help="MAP: a Gaussian prior on the free pose, centred on the scene file's "
                        "pose, with standard deviations DEG degrees per rotation coordinate "
                        "and UNITS scene units per translation coordinate; needs --noise")
    p.add_argument("--noise", type=positive_float, default=None, metavar="S",
                   help="standard deviation of the targets' noise in colour units [0, 1]: "
                        "the weight of --prior-pose against the image residuals")
    p.add_argument("--learning-rate", type=positive_float, default=0.02, metavar="LR",
                   help="adam's learning rate (0.02)")
    p.add_argument("--display-exposure", type=_exposure, default=None, metavar="E|auto",
                   help="scale of the report images comparison.png and progress.gif (a "
                        "number > 0, or auto: the 99th percentile of the targets maps to 1); "
                        "display only, the fit never changes (default: 1 for 8-bit targets, "
                        "auto when a target is 16-bit, i.e. usually linear)")
    p.add_argument("--display-gamma", type=positive_float, default=None, metavar="G",
                   help="display gamma of the report images, x**(1/G) after the exposure "
                        "(default: 1 for 8-bit targets, 2.2 when a target is 16-bit)")
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="output folder")


def _exposure(text: str) -> float | str:
    """argparse `type=`: `auto` or a finite number > 0."""
    return "auto" if text.strip().lower() == "auto" else positive_float(text)


def _display_settings(args, targets) -> tuple[float | str, float]:
    """`(exposure, gamma)` of the report images: the flags, else by bit depth (module
    docstring)."""
    linear = any(t.dtype == np.uint16 for t in targets)
    exposure = args.display_exposure if args.display_exposure is not None else (
        "auto" if linear else 1.0)
    gamma = args.display_gamma if args.display_gamma is not None else (2.2 if linear else 1.0)
    return exposure, gamma


def _prior_pose(text: str) -> tuple[float, float]:
    """argparse `type=`: `DEG,UNITS`, two finite numbers > 0."""
    parts = text.split(",")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected DEG,UNITS (two numbers > 0, e.g. 10,0.01), "
                                         f"got {text!r}")
    return positive_float(parts[0]), positive_float(parts[1])


def _with_pose_prior(free: list, prior_pose, noise) -> list:
    """`free` with a `fitting.Prior` on its `Rigid` (pose) selection from `--prior-pose
    DEG,UNITS` and `--noise S` (see the module docstring); `free` unchanged when neither is
    given. Raises UsageError when one is given without the other or the pose is not free."""
    if prior_pose is None and noise is None:
        return free
    if prior_pose is None:
        raise UsageError("--noise weighs --prior-pose against the image residuals; give "
                         "--prior-pose DEG,UNITS too (or leave --noise out)")
    if noise is None:
        raise UsageError("--prior-pose needs --noise S, the standard deviation of the "
                         "targets' noise in colour units [0, 1] (e.g. 0.02)")
    poses = [k for k, f in enumerate(free) if f.kind is ft.Rigid]
    if not poses:
        raise UsageError("--prior-pose needs the pose free (--free pose, pose.rotation or "
                         "pose.translation)")
    k = poses[0]
    f = free[k]
    options = dict(f.options)
    degrees, units = prior_pose
    rotation = np.full(3, math.radians(degrees))
    translation = np.full(3, units)
    sigma = {"full": np.r_[rotation, translation], "rotation": rotation,
             "translation": translation}[options.get("mode", "full")] / noise
    prior = ft.Prior(sigma)  # mean None: the initial (scene file's) pose
    return [*free[:k], ft.Free(f.where, f.kind, label=f.label, prior=prior, **options),
            *free[k + 1:]]


def _non_negative(text: str) -> float:
    """argparse `type=`: a finite number >= 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return value


def _fraction(text: str) -> float:
    """argparse `type=`: a finite number in (0, 1)."""
    value = positive_float(text)
    if not value < 1:
        raise argparse.ArgumentTypeError(f"must be a finite number > 0 and < 1, got {text}")
    return value


def add_demo_arguments(p: argparse.ArgumentParser) -> None:
    """The options of `diffrast demo`."""
    p.add_argument("-o", "--output", metavar="DIR", default="diffrast-demo",
                   help="output folder (default: ./diffrast-demo)")
    p.add_argument("--steps", type=int_at_least(1), default=30, metavar="N",
                   help="max LM steps (30)")
    p.add_argument("--size", type=int_at_least(8, 1024), default=64, metavar="PX",
                   help="image width and height in pixels (64)")


def _camera_file(path: str) -> sf.CameraSpec:
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise UsageError(f"{path}: camera file not found") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise UsageError(f"{path}: cannot read camera file: {e}") from None
    if "camera" not in data:
        raise UsageError(f"{path}: no [camera] table")
    try:
        return sf.parse_scene({"mesh": {"builtin": "cube"}, "camera": data["camera"]}).camera
    except sf.SceneFileError as e:
        raise UsageError(f"{path}: {e}") from None


def _load_target(path: str):
    try:
        return dr.load_image_levels(path)  # integers: the fit knows the quantisation
    except (OSError, ValueError) as e:
        raise UsageError(f"{path}: cannot read target image: {e}") from None


def _inputs(args):
    """Validated `(spec, cameras, targets)`; raises UsageError / SceneFileError.

    Numeric options are range-checked by argparse (`type=`); the output folder is checked
    here, before anything is loaded or fitted."""
    check_output_folder(Path(args.output))
    check_multistart(args)
    spec = sf.load_scene_file(args.scene)
    if args.camera and len(args.camera) != len(args.target):
        raise UsageError(f"give one --camera per --target ({len(args.target)} targets, "
                         f"{len(args.camera)} cameras), or none")
    cameras = [_camera_file(c) for c in args.camera] or [spec.camera] * len(args.target)
    targets = []
    for k, (path, cam) in enumerate(zip(args.target, cameras)):
        image = _load_target(path)
        h, w = image.shape[:2]
        if (w, h) != (cam.width, cam.height):
            source = args.camera[k] if args.camera else args.scene
            raise UsageError(f"{path}: target image is {w}x{h} but its camera ({source}) "
                             f"renders {cam.width}x{cam.height}; the sizes must match")
        for f in args.start_scale:
            if w % f or h % f:
                raise UsageError(f"{path}: target image is {w}x{h}, which --start-scale "
                                 f"{f} does not divide")
        targets.append(image)
    return spec, cameras, targets  # uint8 / uint16 arrays


def _summary(result) -> str:
    values, initial, se = result.values(), result.initial_values(), result.stderr()
    width = max(len(k) for k in values)
    lines = [f"{'parameter':<{width}}  {'initial':>11}  {'fitted':>12}  {'std err':>9}"]
    for k, v in values.items():
        s = se.get(k, float("nan"))
        lines.append(f"{k:<{width}}  {initial[k]:>11.5g}  {v:>12.6g}  {s:>9.2e}")
    return "\n".join(lines)


def run_fit(args: argparse.Namespace) -> int:
    """`diffrast fit` (see the module docstring); returns the exit code."""
    start = time.perf_counter()
    try:
        spec, cameras, targets = _inputs(args)
    except UsageError as e:
        _error(str(e))
        return 2
    except sf.SceneFileError as e:
        _error(str(e))
        return 2
    try:
        scene, settings = scene_from_spec(spec)
        scene, free = parse_free(args.free, scene)
        free = _with_pose_prior(free, args.prior_pose, args.noise)
        views = [camera_from_spec(c) for c in cameras] if args.camera else [None] * len(targets)
        with _recording() as noted:
            params = ft.Params.create(scene, free, cameras=views)
        starts = args.starts if args.starts > 1 else None
        if args.rotation_starts:
            try:
                starts = ft.starts.pose_starts(params, args.starts, leaf="model")
            except ValueError:
                raise UsageError("--rotation-starts needs one free pose with its rotation "
                                 "(--free pose or pose.rotation)") from None
    except sf.SceneFileError as e:
        _error(f"{args.scene}: {e}")
        return 2
    except (UsageError, ValueError) as e:
        _error(str(e))
        return 2
    geometric = params.geometric
    mode = args.mode if args.mode != "auto" else ("soft" if geometric else spec.render.mode)
    if mode == "hard" and geometric:
        print(f"{PROG}: note: hard mode gives no silhouette gradients for pose/camera",
              file=sys.stderr)
    settings = dataclasses.replace(
        settings, mode=mode,
        sigma=np.asarray(args.sigma or spec.render.sigma, settings.sigma.dtype),
        gamma=np.asarray(args.gamma or spec.render.gamma, settings.gamma.dtype))
    print(f"fitting {params.size} parameters ({', '.join(params.names)}) to "
          f"{len(targets)} target(s) with {args.solver}, {mode} mode")
    solver = ft.make_solver(args.solver, rtol=args.rtol, atol=args.atol,
                            learning_rate=args.learning_rate)
    for w in noted:  # start values moved (texels at 0 or 1): before the fit, once
        print(f"{PROG}: warning: {w}", file=sys.stderr)
    with _recording() as during:  # the same again from fit's own Params, and the checks
        result = ft.fit(scene, [ft.Target(t, camera=v) for t, v in zip(targets, views)],
                        free, solver, settings=settings,
                        loss=ft.LossConfig(pyramid_levels=args.pyramid, robust=args.robust,
                                           silhouette_weight=args.silhouette_weight,
                                           fade=args.fade),
                        steps=args.steps, seed=args.seed, patience=args.patience,
                        min_improvement=args.min_improvement,
                        starts=starts, keep_first=args.keep_first, **round_options(args))
    found = _unique(noted + during + list(result.warnings))
    out = Path(args.output)
    try:
        floats = [t.astype(np.float32) / np.iinfo(t.dtype).max for t in targets]
        from .outputs import write_outputs

        exposure, display_gamma = _display_settings(args, targets)
        with dr.interrupt.shielded():  # a Ctrl-C now must not lose the fitted values
            write_outputs(out, result, floats, spec=spec, exposure=exposure,
                          gamma=display_gamma, warnings=found,
                          cameras=cameras if args.camera else None,
                          target_files=args.target,
                          extra={"solver": args.solver, "seed": args.seed, "mode": mode,
                                 "stopping": {"steps": args.steps, "patience": args.patience,
                                              "min_improvement": args.min_improvement,
                                              "rtol": args.rtol, "atol": args.atol},
                                 "converged": result.converged,
                                 "prior": None if args.prior_pose is None else {
                                     "pose": {"rotation_deg": args.prior_pose[0],
                                              "translation": args.prior_pose[1]},
                                     "noise": args.noise},
                                 "command_line": [PROG, *getattr(args, "argv", sys.argv[1:])],
                                 "versions": _versions(),
                                 "command_wall_time_s": time.perf_counter() - start})
    except OSError as e:
        _error(f"cannot write to {out}: {e.strerror or e}")
        return 1
    print(_summary(result))
    print(f"{result.steps} steps ({result.stopped}), loss {result.initial_loss:.4g} -> "
          f"{result.loss:.4g}, {result.seconds:.1f} s")
    print(f"wrote {out}/ (result.json, fitted.toml, comparison.png, loss.png, progress.gif)")
    if result.stopped != "interrupted":  # after Ctrl-C: the one line of _fit_exit_code only
        for w in found[len(_unique(noted)):]:
            print(f"{PROG}: warning: {w}", file=sys.stderr)
    return _fit_exit_code(result)


@contextlib.contextmanager
def _recording():
    """Collect the `fitting.FitWarning`s issued in the block (a list, filled on exit; other
    warnings pass through to Python's usual handling)."""
    found: list = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ft.FitWarning)
        yield found
    for item in caught:
        if issubclass(item.category, ft.FitWarning):
            found.append(item.message)
        else:
            warnings.showwarning(item.message, item.category, item.filename, item.lineno)


def _unique(items) -> list:
    """`FitWarning`s without repeats (same category and message), in order."""
    seen, out = set(), []
    for w in items:
        key = (type(w), str(w))
        if key not in seen:
            seen.add(key)
            out.append(w)
    return out


EXIT_NOT_CONVERGED = 3
EXIT_INTERRUPTED = 130


def _fit_exit_code(result) -> int:
    """0 for a converged fit; 130 after Ctrl-C (best values so far written); 3 when it did
    not converge (step budget spent, non-finite or diverging loss), with a one-line note."""
    if result.stopped == "interrupted" or dr.interrupt.requested():  # also while writing
        _error(f"interrupted after {result.steps} steps: wrote the best values so far "
               f"(result.json: \"stopped\": \"{result.stopped}\")")
        return EXIT_INTERRUPTED
    if result.converged:
        return 0
    reason = {"max_steps": "it used all --steps", "nan": "the loss became non-finite",
              "diverged": "the loss diverged"}.get(result.stopped, result.stopped)
    _error(f"the fit did not converge ({reason}); the best values so far are written, "
           f"with \"stopped\": \"{result.stopped}\" in result.json")
    return EXIT_NOT_CONVERGED


def _versions() -> dict:
    """Versions of what determines a fit's numbers (for result.json)."""
    import platform
    from importlib import metadata

    out = {"python": platform.python_version()}
    for name in ("diffrast", "jax", "jaxlib", "equinox", "optimistix", "lineax", "numpy"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def run_demo(args: argparse.Namespace) -> int:
    """`diffrast demo`: fit pose, light and material of the built-in object back."""
    start = time.perf_counter()
    folder = Path(args.output)
    try:
        check_output_folder(folder)
    except UsageError as e:
        _error(str(e))
        return 2
    from .demo import run_demo as demo

    print(f"diffrast demo: recovering pose, light and material of the built-in object "
          f"({args.size}x{args.size}, soft mode, Levenberg-Marquardt)")
    try:
        result, table, _ = demo(folder, size=args.size, steps=args.steps)
    except OSError as e:
        _error(f"cannot write to {folder}: {e.strerror or e}")
        return 1
    print(table)
    print(f"{result.steps} steps ({result.stopped}), loss {result.initial_loss:.4g} -> "
          f"{result.loss:.3g}; total {time.perf_counter() - start:.1f} s")
    print(f"outputs in {folder}/: result.json, fitted.toml, comparison.png, loss.png, "
          f"progress.gif, target.png, initial.toml")
    return _fit_exit_code(result)


DEFAULTS_NOTE = """\
defaults vs a Lambertian set-up: the scene file's defaults are a Phong scene. For a matte
object under one light: remove the ambient light (default [[light]] list: ambient 0.2 with
ka = 0.1) or set ka = 0; set ks = 0 (default 0.4, shininess 32) and free material.kd by
name (the 'material' group also frees ka, ks, shininess, and a freed coefficient cannot
start at exactly 0); free only one of kd, the material colour and a light's intensity or
colour (without specular and ambient they enter as one product; the fit warns); give
--silhouette-weight 0 when an RGBA target's alpha only marks the region to compare
(default 0.1 adds silhouette residuals). Report images of 16-bit (linear) targets are
shown with --display-exposure auto --display-gamma 2.2 by default."""


def add_fit_command(sub) -> None:
    """Add `fit` to a `diffrast.cli` subparsers object."""
    p = sub.add_parser("fit", help="fit free scene values to target images",
                       epilog=DEFAULTS_NOTE,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    dcli.add_common_flags(p)
    add_fit_arguments(p)
    p.set_defaults(func=run_fit)


def add_demo_command(sub) -> None:
    """Add `demo` to a `diffrast.cli` subparsers object."""
    p = sub.add_parser("demo",
                       help="recover a known pose, light and material of the built-in object")
    dcli.add_common_flags(p)
    add_demo_arguments(p)
    p.set_defaults(func=run_demo)


COMMANDS = (add_fit_command, add_demo_command, add_lights_command)


def main(argv: Sequence[str] | None = None) -> int:
    """`diffrast render|fit|demo ...`; returns the exit code (see `diffrast.cli`)."""
    return dcli.main(argv, commands=COMMANDS)


def run() -> None:
    """The `diffrast` console entry point."""
    dcli.run(COMMANDS)
