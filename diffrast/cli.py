"""The renderer's command line, and the machinery every `diffrast` command shares.

* `diffrast render SCENE.toml [-o OUT.png] [--mode hard|soft] [--shading flat|gouraud|phong]
  [--size WxH]`: render a scene file (see `diffrast.scene_file`) to a PNG.
* `diffrast --version`.

`python -m diffrast` runs this renderer-only command line. The `diffrast` console script
is the application's (`fitting.app.cli`): the same parser and error handling, with the
`fit` and `demo` commands added through `main(argv, commands=...)`, so this package
never imports the fitting package.

Return codes: 0 success, 1 a runtime failure (an output file could not be written, the
renderer failed), 2 a usage error or an invalid scene file, mesh or image (one line on stderr
that names the key or file at fault), 130 interrupted (Ctrl-C), 143 terminated (SIGTERM).
Every error is one line `diffrast: error: ...` without a traceback; `--debug` (before or
after the command) lets exceptions through with their tracebacks. Compiled programs are kept
in JAX's persistent compilation cache (a per-user folder, see `diffrast.compile_cache`), so a
second run of the same command skips compilation; `--no-compile-cache` (or
`DIFFRAST_NO_COMPILE_CACHE=1`) turns that off. Output paths are checked
before any work is done, and outputs are written atomically (an interrupted write leaves
neither a partial file nor a hidden temporary file).
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import signal
import sys
import time
from pathlib import Path
from collections.abc import Sequence

from diffrast import _interrupt, compile_cache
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


def print_error(message: str) -> None:
    """One line `diffrast: error: message` on stderr."""
    print(f"{PROG}: error: {message}", file=sys.stderr)


class UsageError(Exception):
    """A problem with the command line or its inputs: one line on stderr, exit code 2."""


class _Terminated(BaseException):
    """SIGTERM, raised in the main thread so that `finally` blocks (temporary files) run."""


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors: `diffrast: error: ...` and exit code 2 (no usage
    block; the message points at `--help`)."""

    def error(self, message: str):
        print_error(f"{message} (see {self.prog} --help)")
        raise SystemExit(2)


def _number(kind, text: str, lo, hi, lo_open: bool):
    try:
        value = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected {'an integer' if kind is int else 'a number'}, got {text!r}") from None
    if not math.isfinite(value) or (value <= lo if lo_open else value < lo) or (
            hi is not None and value > hi):
        wanted = f"{'>' if lo_open else '>='} {lo}" + (f" and <= {hi}" if hi is not None else "")
        what = "an integer" if kind is int else "a finite number"
        raise argparse.ArgumentTypeError(f"must be {what} {wanted}, got {text}")
    return value


def int_at_least(lo: int, hi: int | None = None):
    """argparse `type=`: an integer in `[lo, hi]`."""
    def parse(text: str) -> int:
        return _number(int, text, lo, hi, lo_open=False)
    parse.__name__ = "integer"
    return parse


def positive_float(text: str) -> float:
    """argparse `type=`: a finite number > 0."""
    return _number(float, text, 0, None, lo_open=True)


def _nearest_existing(path: Path) -> Path:
    path = path.absolute()
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def _check_writable_folder(folder: Path, option: str, shown: Path) -> None:
    existing = _nearest_existing(folder)
    if not existing.is_dir():
        raise UsageError(f"{option} {shown}: '{existing}' is not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise UsageError(f"{option} {shown}: folder '{existing}' is not writable")


def check_output_image(path: Path, option: str = "-o") -> None:
    """Refuse an image output path that cannot work, before any rendering: an unknown suffix,
    an existing folder, or a parent that is not a writable folder (missing folders are made)."""
    from PIL import Image

    if path.is_dir():
        raise UsageError(f"{option} {path}: is a folder; give a file name such as "
                         f"{path / 'image.png'}")
    suffix = path.suffix.lower()
    fmt = Image.registered_extensions().get(suffix)
    if fmt is None or fmt not in Image.SAVE:
        raise UsageError(f"{option} {path}: unknown image format "
                         f"{path.suffix or '(no suffix)'!r}; use .png (or .jpg, .bmp, .tif)")
    _check_writable_folder(path.parent, option, path)


def check_output_folder(path: Path, option: str = "-o") -> None:
    """Refuse an output folder that is an existing file or lies in a folder we cannot write."""
    if path.exists() and not path.is_dir():
        raise UsageError(f"{option} {path}: exists and is not a folder")
    _check_writable_folder(path, option, path)


def _render_spec(spec: sf.SceneSpec):
    """Build and render `spec`; returns `(rgb as numpy [H W 3], seconds)`.

    `diffrast.render` is jit-compiled itself (and plans its fragment capacity from the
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
    out = Path(args.output) if args.output else Path(Path(args.scene).stem + ".png")
    try:
        check_output_image(out)
        spec = sf.load_scene_file(args.scene)
        width, height = args.size if args.size else (None, None)
        spec = sf.with_overrides(
            spec, width=width, height=height, mode=args.mode, shading=args.shading
        )
    except (sf.SceneFileError, UsageError) as e:
        print_error(str(e))
        return 2
    try:
        rgb, seconds = _render_spec(spec)
        _interrupt.check()  # Ctrl-C during the compilation or the render: stop before writing
    except sf.SceneFileError as e:  # e.g. a mesh file that exists but cannot be read
        print_error(f"{args.scene}: {e}")
        return 2
    except ValueError as e:  # refused before rendering, e.g. an image too large for memory
        print_error(f"{args.scene}: {e}")
        return 2
    try:
        _save(out, rgb)
    except OSError as e:
        print_error(f"cannot write {out}: {e.strerror or e}")
        return 1
    c, r = spec.camera, spec.render
    print(
        f"wrote {out} ({c.width}x{c.height}, {r.mode}, {r.shading} shading); "
        f"rendered in {seconds:.2f} s (first call, compilation included)"
    )
    return 0


def add_common_flags(p: argparse.ArgumentParser, default=argparse.SUPPRESS) -> None:
    """`--debug` and `--no-compile-cache` (accepted before or after a command)."""
    p.add_argument("--debug", action="store_true", default=default,
                   help="show Python tracebacks instead of one-line errors")
    p.add_argument("--no-compile-cache", action="store_true", default=default,
                   help="do not use the persistent compilation cache (see "
                        "diffrast.compile_cache; also DIFFRAST_NO_COMPILE_CACHE=1)")


def build_parser(commands: Sequence = ()) -> argparse.ArgumentParser:
    """The argument parser: `render` plus each `add_command(subparsers)` of `commands`
    (each adds one subcommand whose `func(args) -> int` runs it)."""
    parser = _Parser(
        prog=PROG, description="diffrast: a differentiable mesh renderer in JAX."
    )
    parser.add_argument("--version", action="version", version=f"{PROG} {_version()}")
    add_common_flags(parser, False)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    render = sub.add_parser("render", help="render a scene file to a PNG")
    add_common_flags(render, argparse.SUPPRESS)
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

    for add_command in commands:
        add_command(sub)
    return parser


def _one_line(e: BaseException) -> str:
    """The message of an unexpected exception as one line. A run-time check inside compiled
    code (`eqx.error_if`, e.g. the fragment-capacity overflow) arrives wrapped in a JAX
    runtime error whose text is a traceback; its own message is the line that names it."""
    text = str(e)
    for line in text.splitlines():
        if "EquinoxRuntimeError: " in line:
            return line.split("EquinoxRuntimeError: ", 1)[1].strip()
    first = text.strip().splitlines()[0] if text.strip() else ""
    return f"{type(e).__name__}: {first}" if first else type(e).__name__


def _on_sigterm(signum, frame):
    raise _Terminated()


def main(argv: Sequence[str] | None = None, *, commands: Sequence = ()) -> int:
    """Run the command line (with the extra `commands`, see `build_parser`); returns the exit
    code (see the module docstring)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    previous = None
    try:
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    except ValueError:  # not the main thread: leave signals alone
        pass
    callback_log = logging.getLogger("jax._src.callback")
    log_level = callback_log.level
    if not debug:  # JAX logs the traceback of a failed run-time check before re-raising it
        callback_log.setLevel(logging.CRITICAL)
    try:
        parser = build_parser(commands)
        try:
            args = parser.parse_args(argv)
        except SystemExit as e:  # --help, --version, usage errors: keep main() returning an int
            return e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
        if args.command is None:
            names = ", ".join(parser._subparsers._group_actions[0].choices)  # noqa: SLF001
            print_error(f"a command is required ({names}); see {PROG} --help")
            return 2
        args.argv = argv  # recorded in result.json
        if not args.no_compile_cache:  # before the first compilation of this process
            compile_cache.enable_compile_cache()
        with _interrupt.deferred():  # Ctrl-C never raises inside XLA (see diffrast._interrupt)
            return args.func(args)
    except KeyboardInterrupt:
        if debug:
            raise
        print_error("interrupted")
        return 130
    except _Terminated:
        if debug:
            raise
        print_error("terminated")
        return 143
    except Exception as e:
        if debug:
            raise
        print_error(f"{_one_line(e)} (run with --debug for the traceback)")
        return 1
    finally:
        callback_log.setLevel(log_level)
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def run(commands: Sequence = ()) -> None:
    """A console entry point: `main(commands=commands)`, then exit. After Ctrl-C or SIGTERM
    (exit 130/143)
    the interpreter's teardown is skipped (`os._exit`, after flushing): a second Ctrl-C can
    interrupt XLA mid-compilation, and tearing down its state then can crash the process."""
    code = main(commands=commands)
    if code in (130, 143):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    raise SystemExit(code)


if __name__ == "__main__":
    run()
