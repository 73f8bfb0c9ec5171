"""Writing scene files: a `SceneSpec` as TOML text (through tomli-w), written atomically."""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import tomli_w

from ..io import atomic_path
from ._parse import _describe, parse_scene
from ._schema import SceneFileError, SceneSpec

_HEADER = "# diffrast scene file (see diffrast/scene_file/__init__.py for the schema)\n\n"


def _check_writable(value: Any, key: str) -> None:
    """Raise `SceneFileError` naming `key` for a value TOML cannot hold exactly."""
    if isinstance(value, bool | int | str):
        return
    if isinstance(value, float):
        if not math.isfinite(value):
            raise SceneFileError(key, f"cannot write a non-finite number ({value!r})")
        return
    if isinstance(value, list | tuple):
        for i, item in enumerate(value):
            _check_writable(item, f"{key}[{i}]")
        return
    raise SceneFileError(key, f"cannot write {_describe(value)} to TOML")


def scene_to_toml(spec: SceneSpec, relative_to: str | os.PathLike | None = None) -> str:
    """The TOML text of `spec`. With `relative_to` (a folder), `mesh.path` is written
    relative to it, so the file can move together with its mesh."""
    d = spec.to_dict()
    if "path" in d["mesh"] and relative_to is not None:
        d["mesh"]["path"] = os.path.relpath(d["mesh"]["path"], os.path.abspath(relative_to))
    for name, table in d.items():
        tables = table if name == "light" else [table]
        for i, t in enumerate(tables):
            prefix = f"light[{i}]" if name == "light" else name
            for key, value in t.items():
                _check_writable(value, f"{prefix}.{key}")
    # tomli-w writes `light = []` (no lights) before the tables, and [[light]] otherwise
    return _HEADER + tomli_w.dumps(d)


def dump_scene_file(
    spec_or_dict: SceneSpec | Mapping[str, Any], path: str | os.PathLike, *,
    relative_to: str | os.PathLike | None = None,
) -> SceneSpec:
    """Validate and write a scene as TOML, atomically (`diffrast.io.atomic_path`).

    A dict is validated first, with a relative `mesh.path` taken relative to the destination
    file's folder. `mesh.path` is written relative to that folder, or to `relative_to`
    (the folder the file will be moved to, when it is written into a staging folder first).
    Returns the spec written.
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if isinstance(spec_or_dict, SceneSpec):
        spec = spec_or_dict
    else:
        spec = parse_scene(spec_or_dict, folder)
    text = scene_to_toml(spec, relative_to=folder if relative_to is None else Path(relative_to))
    folder.mkdir(parents=True, exist_ok=True)
    with atomic_path(path if str(path.parent) else folder / path.name) as tmp:
        tmp.write_bytes(text.encode("utf-8"))
    return spec
