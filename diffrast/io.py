"""Reading and writing meshes and images. Every writer is atomic.

Meshes go through trimesh (OBJ, PLY, STL, OFF, GLB/GLTF, ...): `load_mesh` and `save_mesh`
live in `diffrast.mesh_io` and are re-exported here. Images go through Pillow,
except 16-bit PNGs: Pillow (and imageio, which uses Pillow) silently reduces 16-bit RGB PNGs to
8 bits, so those are read and written with pypng.

Atomic writes: the data goes to a temporary file in the destination folder, which then
replaces the destination with `os.replace`; a reader never sees a half-written file, and a
failed write leaves the old file untouched and no temporary file behind.
"""

from __future__ import annotations

import contextlib
import io
import os
import pathlib
import stat
import struct
import tempfile
import zlib
from collections.abc import Iterator, Sequence

import imageio.v3 as iio
import numpy as np
import png
from PIL import Image

from diffrast import _interrupt

__all__ = ["atomic_path", "load_image", "load_image_levels", "load_mesh", "save_gif",
           "save_image", "save_mesh", "to_uint8"]

PathLike = str | os.PathLike


# --------------------------------------------------------------------------- atomic writing


@contextlib.contextmanager
def atomic_path(path: PathLike) -> Iterator[pathlib.Path]:
    """Write a file atomically: yield a temporary path next to `path`; replace `path` by it.

    Write the new content to the yielded path (a new, empty file in the same folder, with the
    same suffix). When the block ends without an exception the file is flushed to disk
    (`os.fsync`), gets the mode of the file it replaces (0o644 for a new file) and replaces
    `path` with `os.replace`, so a reader never sees a half-written file. On any exception
    (`KeyboardInterrupt` included) the temporary file is removed and `path` is untouched.
    A Ctrl-C that arrived while writing (deferred, see `diffrast._interrupt`) discards the new
    file and raises `KeyboardInterrupt` instead of replacing `path`.

    **Arguments:**

    - `path`: the destination file; its folder must exist (`FileNotFoundError` otherwise).

    **Returns:**

    A context manager yielding the temporary `pathlib.Path`.
    """
    path = pathlib.Path(path)
    if not path.parent.is_dir():
        raise FileNotFoundError(f"cannot write '{path}': folder '{path.parent}' does not exist")
    tmp = None
    try:  # the temporary file is removed on any exception, KeyboardInterrupt included
        fd, name = tempfile.mkstemp(
            dir=path.parent, prefix=f".{path.name}.", suffix=f".tmp{path.suffix}"
        )
        tmp = pathlib.Path(name)
        os.close(fd)
        yield tmp
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        _interrupt.check()
        mode = stat.S_IMODE(path.stat().st_mode) if path.exists() else 0o644
        os.chmod(tmp, mode)  # mkstemp creates 0600 files
        os.replace(tmp, path)
    finally:
        if tmp is not None:
            tmp.unlink(missing_ok=True)


def _atomic_write(path: PathLike, data: bytes | str) -> None:
    """Write `data` (str as UTF-8, newlines as written) to `path` through `atomic_path`.
    Images, meshes and the fit's JSON are written with it."""
    if isinstance(data, str):
        data = data.encode("utf-8")
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def _existing_file(path: PathLike, what: str) -> pathlib.Path:
    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what}: no such file: '{path}'")
    return path


# --------------------------------------------------------------------------- colours: 8 bits


def to_uint8(values) -> np.ndarray:
    """Float colour values → 8 bits: `round(255·clip(x, 0, 1))` as uint8, any shape.

    The one float → uint8 conversion of diffrast (images, textures, vertex colours). Raises
    `ValueError` for NaN or infinite values.
    """
    values = np.asarray(values, dtype=np.float64)
    if not np.all(np.isfinite(values)):
        raise ValueError("cannot convert non-finite (NaN/inf) colour values to 8 bits")
    return np.round(255.0 * np.clip(values, 0.0, 1.0)).astype(np.uint8)


# --------------------------------------------------------------------------- images: 16-bit PNG


def _png_bit_depth(path: pathlib.Path) -> int | None:
    """The bit depth from a PNG's IHDR chunk, or None for a file that is not a PNG."""
    with open(path, "rb") as f:
        try:
            kind, header = png.Reader(file=f).chunk()  # checks the signature, reads IHDR
        except (png.Error, EOFError, struct.error, ValueError):
            return None
    return header[8] if kind == b"IHDR" and len(header) == 13 else None


def _read_png16(path: pathlib.Path) -> np.ndarray:
    """Decode a 16-bit PNG with pypng: `[H, W, C]` uint16, C = 1, 2, 3 or 4 (a tRNS colour
    key on grey/RGB images becomes an alpha channel)."""
    with open(path, "rb") as f:
        width, height, rows, info = png.Reader(file=f).asDirect()
        pixels = np.array([np.asarray(row, np.uint16) for row in rows], dtype=np.uint16)
    return pixels.reshape(height, width, info["planes"])


def _png16_bytes(pixels: np.ndarray, path: pathlib.Path) -> bytes:
    """`[H, W]` / `[H, W, 3|4]` uint16 as the bytes of a 16-bit PNG (pypng)."""
    if path.suffix.lower() != ".png":
        raise ValueError(
            f"save_image: a uint16 image can only be written as a 16-bit PNG; got '{path}' "
            f"(use the suffix .png, or float/uint8 values for 8 bits)"
        )
    height, width = pixels.shape[:2]
    planes = 1 if pixels.ndim == 2 else pixels.shape[2]
    writer = png.Writer(width, height, greyscale=planes == 1, alpha=planes == 4, bitdepth=16)
    buffer = io.BytesIO()
    writer.write_array(buffer, pixels.reshape(-1))
    return buffer.getvalue()


# --------------------------------------------------------------------------- images: API


def _pillow_image(path: pathlib.Path) -> tuple[np.ndarray, float]:
    """Read an 8-bit (or 16-bit grey) image with Pillow: `([H, W, C] array, full scale)`."""
    with Image.open(path) as im:
        im.load()
        if im.mode in ("I;16", "I;16L", "I;16B", "I;16N"):
            return np.asarray(im, dtype=np.uint16)[..., None], 65535.0
        has_alpha = im.mode in ("RGBA", "LA", "PA", "La", "RGBa") or "transparency" in im.info
        rgb = im.convert("RGBA" if has_alpha else "RGB")
        return np.asarray(rgb), 255.0


def load_image(path: PathLike) -> np.ndarray:
    """Read an image as float32 `[H, W, 3]` RGB or `[H, W, 4]` RGBA in [0, 1], top row first.

    8-bit images (PNG, JPEG, anything Pillow reads) are divided by 255; 16-bit PNGs keep all
    16 bits (divided by 65535). Grey images are expanded to RGB; an alpha channel (or a PNG
    transparency key) is kept as the fourth channel. Values are returned as stored (no
    colour-space conversion). `load_image_levels` gives the integers instead.
    """
    pixels = load_image_levels(path)
    return pixels.astype(np.float32) / np.float32(np.iinfo(pixels.dtype).max)


def load_image_levels(path: PathLike) -> np.ndarray:
    """`load_image` without the scaling: the stored integers, uint8 or uint16 (16-bit PNGs,
    16-bit grey images) `[H, W, 3|4]`. The dtype says how finely the image was quantised
    (what `fitting.Target` uses for honest standard errors)."""
    path = _existing_file(path, "load_image")
    if _png_bit_depth(path) == 16:
        try:
            pixels, scale = _read_png16(path), 65535.0
        except (png.Error, zlib.error, struct.error, ValueError, IndexError, EOFError) as err:
            if str(err).startswith("load_image:"):
                raise
            raise ValueError(f"load_image: '{path}' is a corrupt or truncated 16-bit PNG "
                             f"({err})") from err
    else:
        try:
            pixels, scale = _pillow_image(path)
        # PIL.UnidentifiedImageError is an OSError; a damaged PNG can also raise SyntaxError
        # ("broken PNG file"), zlib.error, struct.error or EOFError
        except (OSError, SyntaxError, ValueError, zlib.error, struct.error, EOFError) as err:
            raise ValueError(f"load_image: cannot read '{path}' as an image: {err}") from err
    if pixels.shape[-1] in (1, 2):  # grey (+ alpha) → RGB (+ alpha)
        grey = pixels[..., :1]
        pixels = np.concatenate([grey, grey, grey, pixels[..., 1:]], axis=-1)
    return np.asarray(pixels, np.uint16 if scale == 65535.0 else np.uint8)


def _image_array(image, what: str) -> np.ndarray:
    """`[H, W]` / `[H, W, 1|3|4]` → `[H, W]` / `[H, W, 3|4]`, else `ValueError`."""
    image = np.asarray(image)
    if image.ndim == 3 and image.shape[-1] == 1:
        image = image[..., 0]
    if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[-1] not in (3, 4)):
        raise ValueError(
            f"{what}: image must have shape (H, W), (H, W, 3) or (H, W, 4); got "
            f"{image.dtype}{list(image.shape)}"
        )
    return image


def _image_to_uint8(image, what: str) -> np.ndarray:
    """`[H, W]` / `[H, W, 1|3|4]` float in [0, 1] (or uint8) → uint8 `[H, W(, C)]`."""
    image = _image_array(image, what)
    if image.dtype == np.uint8:
        return image
    if not np.issubdtype(image.dtype, np.floating):
        raise TypeError(
        f"{what}: image must be float in [0, 1], uint8 or uint16 (PNG); got {image.dtype}"
    )
    return to_uint8(image)


def save_image(path: PathLike, image) -> None:
    """Write an `[H, W, 3]` RGB or `[H, W, 4]` RGBA (or `[H, W]` grey) image atomically.

    Float values are stored as 8 bits, `round(255·clip(C, 0, 1))` (`to_uint8`); uint8 input
    is stored as is; uint16 input is stored as a 16-bit PNG (the suffix must be `.png`;
    `load_image_levels` reads the same integers back). Row 0 is the top row. The format comes
    from the suffix (PNG recommended; JPEG has no alpha channel).
    """
    path = pathlib.Path(path)
    if np.asarray(image).dtype == np.uint16:
        _atomic_write(path, _png16_bytes(_image_array(image, "save_image"), path))
        return
    pixels = _image_to_uint8(image, "save_image")
    file_format = Image.registered_extensions().get(path.suffix.lower())
    if file_format is None:
        raise ValueError(f"save_image: unknown image format {path.suffix!r} for '{path}'")
    buffer = io.BytesIO()
    try:
        Image.fromarray(pixels).save(buffer, format=file_format)
    except OSError as err:
        raise ValueError(f"save_image: cannot write this image as {file_format}: {err}") from err
    _atomic_write(path, buffer.getvalue())


def save_gif(path: PathLike, frames: Sequence | np.ndarray, fps: float | int = 20.0) -> None:
    """Write an animated GIF (looping forever) atomically.

    **Arguments:**

    - `path`: destination `.gif`.
    - `frames`: `[T, H, W, 3]` float in [0, 1] (`round(255·clip)`) or uint8, or a sequence
        of `[H, W, 3]` frames.
    - `fps`: frames per second (GIF stores the delay in 1/100 s, so it is rounded).
    """
    if fps <= 0:
        raise ValueError(f"save_gif(fps=...) must be positive; got {fps}")
    pixels = np.stack([_image_to_uint8(f, "save_gif") for f in frames])
    if pixels.ndim == 3:
        pixels = np.repeat(pixels[..., None], 3, axis=-1)
    if pixels.shape[-1] == 4:
        pixels = pixels[..., :3]
    data = iio.imwrite("<bytes>", pixels, extension=".gif", duration=1000.0 / fps, loop=0)
    _atomic_write(path, data)


# Mesh IO lives in `diffrast.mesh_io`, which imports the helpers above (`_atomic_write`,
# `_existing_file`, `to_uint8`); imported last so that the names it needs already exist.
from diffrast.mesh_io import load_mesh as load_mesh  # noqa: E402
from diffrast.mesh_io import save_mesh as save_mesh  # noqa: E402
