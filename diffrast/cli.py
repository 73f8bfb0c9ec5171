"""The ``diffrast`` command line.

* ``diffrast render SCENE.toml [-o OUT.png] [--mode hard|soft] [--shading flat|gouraud|phong]
  [--size WxH]``: render a scene file (see :mod:`diffrast.scene_file`) to a PNG.
* ``diffrast fit SCENE.toml --target IMG [--target IMG ...] --free pose,light,material
  [--solver lm|gn|dogleg|bfgs|adam] [--steps N] [--seed S] -o OUTDIR``: fit the free values
  of a scene to target images (see :mod:`fitting.command`).
* ``diffrast demo [-o DIR]``: recover a known pose, light and material of the built-in
  object from a rendered target and write the fit outputs to ``./diffrast-demo``.
* ``diffrast --version``.

Return codes: 0 success, 1 an output file could not be written, 2 a usage error or an invalid
scene file (one line on stderr that names the key at fault).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Sequence

from diffrast import scene_file as sf

PROG = "diffrast"


def _version() -> str:
    try:
        from importlib.metadata import PackageNotFoundError, version

        return version("diffrast")
    except PackageNotFoundError:
        import diffrast

        return getattr(diffrast, "__version__", "unknown")


def _size(text: str) -> tuple[int, int]:
    try:
        return sf.parse_size(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _error(message: str) -> None:
    print(f"{PROG}: error: {message}", file=sys.stderr)


def _render_spec(spec: sf.SceneSpec):
    """Build and render ``spec``; returns ``(rgb as numpy [H W 3], seconds)``.

    ``diffrast.render`` is jit-compiled itself (and plans its fragment capacity from the
    concrete scene), so it is called directly. The time is wall-clock for this first call,
    compilation included.
    """
    import jax
    import numpy as np

    import diffrast as dr

    scene, settings = sf.build_scene(spec)
    start = time.perf_counter()
    out = dr.render(scene, settings)
    rgb = jax.block_until_ready(out.rgb)
    seconds = time.perf_counter() - start
    return np.asarray(rgb), seconds


def _save(path: Path, rgb) -> None:
    import diffrast as dr

    path.parent.mkdir(parents=True, exist_ok=True)
    dr.save_image(path, rgb)


def cmd_render(args: argparse.Namespace) -> int:
    try:
        spec = sf.load_scene_file(args.scene)
        width, height = args.size if args.size else (None, None)
        spec = sf.with_overrides(
            spec, width=width, height=height, mode=args.mode, shading=args.shading
        )
    except sf.SceneFileError as e:
        _error(str(e))
        return 2
    out = Path(args.output) if args.output else Path(Path(args.scene).stem + ".png")
    try:
        rgb, seconds = _render_spec(spec)
    except sf.SceneFileError as e:  # e.g. a mesh file that exists but cannot be read
        _error(f"{args.scene}: {e}")
        return 2
    try:
        _save(out, rgb)
    except OSError as e:
        _error(f"cannot write {out}: {e.strerror or e}")
        return 1
    c, r = spec.camera, spec.render
    print(
        f"wrote {out} ({c.width}x{c.height}, {r.mode}, {r.shading} shading); "
        f"rendered in {seconds:.2f} s (first call, compilation included)"
    )
    return 0


def cmd_fit(args: argparse.Namespace) -> int:
    """Fit a scene to target images (the logic lives in :mod:`fitting.command`)."""
    from fitting.command import run_fit

    return run_fit(args)


def cmd_demo(args: argparse.Namespace) -> int:
    """Recover pose, light and material of the built-in object (:mod:`fitting.demo`)."""
    from fitting.command import run_demo

    return run_demo(args)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG, description="diffrast: a differentiable mesh renderer in JAX."
    )
    parser.add_argument("--version", action="version", version=f"{PROG} {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    render = sub.add_parser("render", help="render a scene file to a PNG")
    render.add_argument("scene", metavar="SCENE.toml", help="scene file")
    render.add_argument(
        "-o", "--output", metavar="OUT.png", help="output image (default: SCENE's name .png)"
    )
    render.add_argument("--mode", choices=sf.MODES, help="override render.mode")
    render.add_argument("--shading", choices=sf.SHADINGS, help="override render.shading")
    render.add_argument(
        "--size", type=_size, metavar="WxH", help="override camera.width and camera.height"
    )
    render.set_defaults(func=cmd_render)

    from fitting.command import add_demo_arguments, add_fit_arguments

    fit = sub.add_parser("fit", help="fit free scene values to target images")
    add_fit_arguments(fit)
    fit.set_defaults(func=cmd_fit)

    demo = sub.add_parser(
        "demo", help="recover a known pose, light and material of the built-in object"
    )
    add_demo_arguments(demo)
    demo.set_defaults(func=cmd_demo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help, --version, usage errors: keep main() returning an int
        return e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
    if args.command is None:
        parser.print_usage(sys.stderr)
        _error("a command is required (render, fit, demo)")
        return 2
    args.argv = list(sys.argv[1:] if argv is None else argv)  # recorded in result.json
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
