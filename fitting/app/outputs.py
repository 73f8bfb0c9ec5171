"""The output folder of a fit (`diffrast fit`, `diffrast demo` and the examples).

`write_outputs(folder, result, targets, spec=..., ...)` writes

* `result.json` — solver, iterations, why it stopped, final and initial loss, loss history,
  wall time, `warnings` (identifiability, noise model, start values: `kind` and `message`,
  see `fitting.uncertainty`), the checks behind them under `standard_errors` (`condition`,
  `unidentified`, `stderr_factor`, residual and rounding RMS), every free value (initial,
  fitted, standard error, spatially correlated standard error; `null` when unidentifiable)
  under its path label (`model.translation`, `lights[1].position`, `camera.fov_y`), the
  fitted scene (`fitted`, the scene-file dict), the cameras of every view, and the names of
  the files below;
* `fitted.toml` (when the initial scene file `spec` is given) — the scene with the fitted
  values (renderable by `diffrast render`; with
  free per-vertex colours or texture the mesh is written to `fitted_mesh.ply` /
  `fitted_mesh.obj` and referenced). Not written when the fit's scene is a custom tree
  (`build`, e.g. a scene graph: not in the scene schema; `result.json` still lists them);
* `comparison.png` (target | initial | fitted | |difference|, one row per view),
  `loss.png` (loss curve), `progress.gif` (renders of view 0 during the fit),
  `fitted_view{k}.png` and `initial_view{k}.png`.

`comparison.png` and `progress.gif` are for the eye: they go through the display mapping
`clip(exposure · x, 0, 1) ** (1/gamma)` (`report.display`; `exposure="auto"` maps the 99th
percentile of the targets to 1), recorded under `display` in `result.json`. The default
(1, 1) shows values as they are, right for 8-bit display-referred targets; linear data
(16-bit photos) wants `"auto"` and 2.2. The renders `*_view{k}.png` are written as
`diffrast render` writes them (unmapped), and nothing of the fit depends on the mapping.

All writers are atomic (`diffrast.save_image`, `save_gif`, `dump_scene_file`), and the set
is too: it is staged in a hidden folder and moved into place with `result.json` last (see
`write_outputs`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import tempfile
from collections import OrderedDict
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import diffrast as dr
from diffrast import scene_file as sf
import fitting as ft
from fitting import FitResult

from . import report
from .scenes import fitted_mesh, fitted_spec

__all__ = ["parameter_table", "write_outputs", "write_json"]

_UNITS = {"translation": "world units", "rotation_vector_deg": "degrees (axis·angle)",
          "position": "world units", "direction": "unit vector", "intensity": "",
          "eye": "world units", "target": "world units", "up": "unit vector",
          "fov_y": "degrees", "height_world": "world units", "color": "RGB in [0, 1]",
          "colors": "RGB in [0, 1]", "texture": "RGB in [0, 1]", "focal": "pixels",
          "principal": "pixels"}


def _finite(x: float):
    return float(x) if math.isfinite(x) else None


def parameter_table(result: FitResult) -> "OrderedDict[str, dict]":
    """`{name: {"initial", "value", "stderr", "unit"[, "stderr_spatial"]}}` per user-facing
    value of the fit (`model.translation`, `lights[1].position`, `material.ks`, …; vectors
    as lists; `stderr_spatial`: see `fitting.uncertainty`, when computed)."""
    params = result.params
    value = np.asarray(params.user_vector(jnp.asarray(result.y, params.dtype)), np.float64)
    initial = np.asarray(params.user_vector(jnp.asarray(result.y0, params.dtype)), np.float64)
    unc = result.uncertainty
    stderr = (np.full(value.shape, np.nan) if unc is None
              else np.asarray(unc.stderr, np.float64))
    spatial = (None if unc is None or unc.stderr_spatial is None
               else np.asarray(unc.stderr_spatial, np.float64))
    table: OrderedDict[str, dict] = OrderedDict()
    for name, shape, sl in params.parts():
        se = [None if result.uncertainty is None else _finite(v) for v in stderr[sl]]
        unit = _UNITS.get(name.rsplit(".", 1)[-1], "")
        if name.startswith("lights[") and name.endswith(".color"):
            unit = "RGB factor >= 0 (the light's RGB intensity is color * intensity)"
        entry = {"initial": initial[sl].tolist(), "value": value[sl].tolist(), "stderr": se,
                 "unit": unit}
        if spatial is not None:
            entry["stderr_spatial"] = [_finite(v) for v in spatial[sl]]
        if shape == ():
            entry.update({k: entry[k][0] for k in ("initial", "value", "stderr",
                                                   "stderr_spatial") if k in entry})
        table[name] = entry
    return table


def write_json(path: Path, data) -> None:
    """Write JSON atomically (strict: no NaN/inf)."""
    text = json.dumps(data, indent=2, allow_nan=False) + "\n"
    with dr.atomic_path(path) as tmp:
        tmp.write_bytes(text.encode("utf-8"))


_STAGING = ".partial-"


def write_outputs(folder, result: FitResult, targets, *, spec: sf.SceneSpec | None = None,
                  cameras=None, target_files=None, extra: dict | None = None,
                  exposure: float | str = 1.0, gamma: float = 1.0,
                  warnings=None) -> dict:
    """Write the output folder (see the module docstring); returns `{what: path}`.

    `warnings`: the `fitting.FitWarning`s to record under `warnings` in `result.json`
    (None: the fit's own, `result.warnings`).

    `exposure` (> 0, or `"auto"`) and `gamma` (> 0) are the display mapping of
    `comparison.png` and `progress.gif` (see the module docstring).

    `targets` are the target images (`[H W 3|4]` arrays or `fitting.Target`s, one per view);
    `spec` the initial scene file (its non-free values are kept in `fitted.toml`; None: no
    scene file is written), `cameras` the views' `CameraSpec`s (an entry None, or
    `cameras=None`: the scene's own, fitted camera), `target_files` their file names (for the
    record), `extra` more JSON keys.

    Nothing is lost if the process dies while writing: every file is first written into a
    hidden staging folder inside `folder` (`.partial-*`, removed on any exception and, if a
    kill left one behind, by the next call), then moved into place with `result.json` last,
    so `folder` holds either the previous complete set or the new one with its `result.json`
    (a kill within the few renames can leave new files beside the previous `result.json`).
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for stale in folder.glob(_STAGING + "*"):
        shutil.rmtree(stale, ignore_errors=True)
    staging = Path(tempfile.mkdtemp(dir=folder, prefix=_STAGING))
    try:
        images = _images(targets)
        shown = _display(images, exposure, gamma)
        staged = _write_all(staging, folder, result, spec, images, cameras=cameras,
                            target_files=target_files, extra=extra, shown=shown,
                            warnings=warnings)
        paths = {}
        named = set(staged.values())
        for p in sorted(staging.iterdir()):  # files beside a mesh (an OBJ's .mtl and texture)
            if p not in named:
                os.replace(p, folder / p.name)
        for what, p in sorted(staged.items(), key=lambda item: item[0] == "result"):
            paths[what] = folder / p.name
            os.replace(p, paths[what])
        return paths
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _display(targets, exposure, gamma) -> dict:
    """The `display` record: `exposure` (resolved), `gamma`, how `exposure` was chosen."""
    if isinstance(exposure, str):
        if exposure != "auto":
            raise ValueError(f"write_outputs(exposure=...) must be a number > 0 or 'auto'; "
                             f"got {exposure!r}")
        value, rule = report.auto_exposure(targets), (
            f"auto: the {report.AUTO_PERCENTILE:g}th percentile of the targets maps to 1")
    else:
        value, rule = float(exposure), "given"
    report.display(np.zeros((1, 1, 3)), value, gamma)  # validates both
    return OrderedDict(exposure=value, gamma=float(gamma), exposure_rule=rule,
                       applies_to=["comparison.png", "progress.gif"])


def _images(targets) -> list[np.ndarray]:
    return [np.asarray(t.rgb) if isinstance(t, ft.Target) else np.asarray(t)[..., :3]
            for t in targets]


def _write_all(folder: Path, final: Path, result: FitResult, spec: sf.SceneSpec | None, targets, *,
               cameras, target_files, extra, shown, warnings) -> dict:
    """`write_outputs`' files, written into `folder`; references point into `final`."""
    params = result.params
    cameras = list(cameras) if cameras is not None else [None] * len(result.renders)
    paths = {}
    values = {k: np.asarray(jax.device_get(v), np.float64)
              for k, v in params.values(jnp.asarray(result.y, params.dtype)).items()}
    scene_tree = isinstance(params.tree, dr.Scene) and spec is not None
    fitted = fitted_spec(spec, values) if scene_tree else spec
    mesh = fitted_mesh(params.tree.mesh, values) if scene_tree else None
    if mesh is not None:
        mesh_path = folder / ("fitted_mesh.obj" if mesh.texture is not None
                              else "fitted_mesh.ply")
        dr.save_mesh(mesh, mesh_path)
        fitted = dataclasses.replace(
            fitted, mesh=sf.MeshSpec(path=str((final / mesh_path.name).resolve())))
        paths["mesh"] = mesh_path
    if scene_tree:
        paths["scene"] = folder / "fitted.toml"
        sf.dump_scene_file(fitted, paths["scene"], relative_to=final)
    for k, (init, fit) in enumerate(zip(result.initial_renders, result.renders)):
        for tag, img in (("initial", init), ("fitted", fit)):
            p = folder / f"{tag}_view{k}.png"
            dr.save_image(p, np.clip(img, 0, 1))
            paths[f"{tag}_view{k}"] = p
    paths["comparison"] = folder / "comparison.png"
    exposure, gamma = shown["exposure"], shown["gamma"]
    dr.save_image(paths["comparison"], report.comparison(
        targets, result.initial_renders, result.renders, exposure=exposure, gamma=gamma))
    paths["loss"] = folder / "loss.png"
    dr.save_image(paths["loss"], report.loss_plot(result.losses, result.stage_ends))
    paths["progress"] = folder / "progress.gif"
    frames = result.frames or [report.to_uint8(result.initial_renders[0]),
                               report.to_uint8(result.renders[0])]
    if (exposure, gamma) != (1.0, 1.0):  # the frames are 8-bit already: mapped from those
        frames = [report.to_uint8(report.display(f, exposure, gamma)) for f in frames]
    frames = frames + [frames[-1]] * 5  # hold the last frame
    dr.save_gif(paths["progress"], np.stack(frames), fps=8)
    unc = result.uncertainty
    data = OrderedDict(
        solver=result.solver,
        iterations=result.steps,
        stopped=result.stopped,
        solver_result=result.result,
        final_loss=result.loss,
        initial_loss=result.initial_loss,
        wall_time_s=result.seconds,
        free=list(params.names),
        parameters=parameter_table(result),
        standard_errors=None if unc is None else OrderedDict(
            method="cov = s2 (J^T J)^-1 at the optimum, delta method to user units",
            s2=_finite(unc.s2), residuals=unc.m, parameters=unc.n, rank=unc.rank,
            condition=_finite(unc.condition),
            unidentified=[list(g) for g in unc.unidentified],
            stderr_factor=_finite(unc.stderr_factor),
            spatial_method=None if unc.stderr_spatial is None else (
                f"sandwich A S A^T, 2-D Bartlett kernel over neighbouring pixels (bandwidth "
                f"up to {unc.bandwidth} px): stderr_spatial per parameter"),
            residual_rms=_finite(unc.residual_rms),
            rounding_rms=_finite(unc.quantization_rms)),
        warnings=[OrderedDict(kind=type(w).__name__, message=str(w))
                  for w in (result.warnings if warnings is None else warnings)],
        display=shown,
        loss_history=result.losses,
        stage_ends=result.stage_ends,
        fitted=fitted.to_dict() if spec is not None else None,
        views=[(fitted.camera if c is None else c).to_dict() for c in cameras]
        if spec is not None else None,
        targets=list(target_files) if target_files is not None else None,
        multistart_losses=None if result.start_losses is None else [
            _finite(v) for v in np.asarray(result.start_losses).tolist()],
        multistart_round_losses=[[_finite(v) for v in np.asarray(losses).tolist()]
                                 for losses in result.round_losses]
        if len(result.round_losses) > 1 else None,
        multistart_finalists=[OrderedDict(start=f.start, loss=_finite(f.loss), steps=f.steps,
                                          stopped=f.stopped)
                              for f in result.finalists] or None,
        renders={k: p.name for k, p in paths.items() if k != "scene"},
        fitted_scene=paths["scene"].name if "scene" in paths else None,
    )
    if extra:
        data.update(extra)
    paths["result"] = folder / "result.json"
    write_json(paths["result"], data)
    return paths
