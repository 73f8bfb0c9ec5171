"""The fitting methods `benchmarks.pose_success` compares: which `fitting.fit` each one is,
its multi-start grid, and how many renders a fit took.

* `lm-soft`: Levenberg–Marquardt, soft renderer at σ = 1e-4, γ = 1e-3, 40 steps;
* `lm-anneal`: the same with σ annealed 3e-3 → 3e-4 → 1e-4 and a 3-level pyramid;
* `lm-sigma`: the σ annealing alone (no pyramid); `lm-pyramid`: the pyramid alone (σ = 1e-4,
  40 steps) — the two halves of `lm-anneal`, to tell which one widens the basin;
* `lm-hard`: Levenberg–Marquardt on the hard renderer (shading gradients only);
* `adam`: Adam (optax, learning rate 0.02), soft as `lm-anneal`, 300 steps;
* `multistart`: `lm-anneal` from 8 starts (the initial rotation composed with the identity
  and 7 rotations by 90°/180° about the axes), 6 steps each, the best continued. The 8
  starts are one batch spread over every visible device (`fitting.fit(starts=...)`, the
  sharded multi-start of `fitting.driver.run_batch`; on CPU
  `XLA_FLAGS=--xla_force_host_platform_device_count=N` gives N host devices), one start
  after another on each device; the JSON records the device count.
* `multistart24`: the same from the 24 rotations of the cube (every rotation lies within 62°
  of one of them; of the 8 above, some lie ~125° away: `--start-coverage`).
* `multistart24-keep3`: the same, but the 3 best starts after the 6 steps each continue
  through the whole schedule and the lowest final loss wins (`fitting.fit(keep=3)`): at σ =
  3e-3 on the coarsest pyramid level a near-symmetric wrong pose can lead after 6 steps.
* `multistart60-keep3`: the same from the 60 rotations of the icosahedral group (every
  rotation lies within 44.3° of one of them, 45 % within 30°; the cube's 24: 62.7°, 18 %).
* `multistart60-keep3-s4`: the same with the 6 first steps on a pixel grid 4× coarser
  (`fitting.fit(start_scale=4)`: 16² for 64² images, 16× fewer pixels); only the 3
  finalists render at full size.
* `multistart240-keep3-s4`: the same from 240 rotations spread evenly over SO(3)
  (`fitting.starts.rotation_starts(240)`: the identity and a Super-Fibonacci spiral; every
  rotation within 38° of one of them, 98 % within 30°: `--start-coverage`).
* `multistart240-keep3-first-s4`: the same, the first start (the initial guess itself) carried
  through as a fourth finalist when it is not among the 3 best (`fitting.fit(keep_first=True)`).
* `multistart240-r24-keep3-first-s4`: the same with a second round (`fitting.fit`'s rounds:
  `start_steps=(6, 6), start_scale=(4, 2), keep=(24, 3)`): the 24 best starts after the 6
  steps at 16² (and the first start) take 6 more at 32², and the 3 best of those (and the
  first) are the finalists.

`METHOD+fade` (e.g. `lm-soft+fade`): the same with `fitting.LossConfig(fade=True)`, the
colours compared faded to the background where the coverage is below 1/2, and the target
formed the same way (`fitting.losses.fade_to_background`). Without it the soft blend's colour
jumps where a pixel's last, nearly transparent candidate leaves the cut-off radius (the
background's softmax weight vanishes for γ = 1e-3), a discontinuity of the loss in the pose
that stalls Levenberg–Marquardt when the target's silhouette is elsewhere.

Renders per fit (`renders`): `lm-*` and `multistart*` count one render per residual
evaluation and one per Jacobian column (6) per step (every start's steps in every round, and
every finalist's; `-s4`'s start renders, of 16× fewer pixels, count as one each too); Adam
one render and one backward pass (about 3 renders) per step.
"""

from __future__ import annotations

import math

import numpy as np

METHODS = ("lm-soft", "lm-anneal", "lm-sigma", "lm-pyramid", "lm-hard", "adam", "multistart",
           "multistart24", "multistart24-keep3", "multistart60-keep3", "multistart60-keep3-s4",
           "multistart240-keep3-s4", "multistart240-keep3-first-s4",
           "multistart240-r24-keep3-first-s4")
ANNEAL = ((3e-3, 3e-2, 12), (3e-4, 3e-3, 12), (1e-4, 1e-3, 16))  # (σ, γ, steps) per stage
RENDERS_PER_STEP = {"lm": 7, "adam": 3}  # LM: residuals + 6 Jacobian columns


def parse_method(method: str) -> tuple[str, bool]:
    """`METHOD[+fade]` -> `(METHOD, fade)`; a ValueError names an unknown method or option."""
    base, plus, option = method.partition("+")
    if base not in METHODS or (plus and option != "fade"):
        raise ValueError(f"unknown method {method!r}; choose from {', '.join(METHODS)} "
                         "(each optionally with +fade)")
    return base, bool(plus)


def cube_starts() -> np.ndarray:
    """Rotation vectors of the identity and 7 rotations by 90°/180° about the axes."""
    h, f = math.pi / 2, math.pi
    return np.array([[0, 0, 0], [h, 0, 0], [-h, 0, 0], [0, h, 0], [0, -h, 0], [0, 0, h],
                     [0, 0, -h], [f, 0, 0]], np.float64)


def cube_group() -> np.ndarray:
    """Rotation vectors of the 24 rotations of the cube (scipy's octahedral group): every
    rotation is within 62.8° of one of them (8 cube starts: some ~125° away)."""
    from scipy.spatial.transform import Rotation

    return Rotation.create_group("O").as_rotvec()


def icosahedral_group() -> np.ndarray:
    """Rotation vectors of the 60 rotations of the icosahedron (scipy's group "I"): every
    rotation is within 44.3° of one of them."""
    from scipy.spatial.transform import Rotation

    return Rotation.create_group("I").as_rotvec()


def _rotation_starts_240() -> np.ndarray:
    from fitting.starts import rotation_starts

    return rotation_starts(240)


# The multi-start grids by the methods' first part.
GRIDS = {"multistart": cube_starts, "multistart24": cube_group,
         "multistart60": icosahedral_group, "multistart240": _rotation_starts_240}


def start_grids() -> dict:
    """`{name: rotation vectors [S 3]}` of every multi-start grid (`GRIDS`, each made)."""
    return {name: make() for name, make in GRIDS.items()}


def multistart_options(method: str) -> dict:
    """The `fitting.fit` multi-start arguments of a `multistart*` method (`parse_method`'s
    base): the grid by the name's first part as 6-vectors (rotation, zero translation), the
    rounds (`-r24`: two), `keep` (`-keep3`), `keep_first` (`-first`), the coarse grid (`-s4`)."""
    rotations = GRIDS[method.split("-")[0]]()  # only the grid the method uses
    ys = np.zeros((len(rotations), 6))
    ys[:, :3] = rotations
    keep, scale = 3 if "-keep3" in method else 1, 4 if method.endswith("-s4") else 1
    rounds = (dict(start_steps=(6, 6), start_scale=(scale, scale // 2), keep=(24, keep))
              if "-r24" in method else dict(start_steps=6, start_scale=scale, keep=keep))
    return dict(starts=ys, keep_first="-first" in method, **rounds)


def fit_pose(scene, target_pose, initial_pose, method: str):
    """Fit the pose of `scene`'s mesh with `method` (`METHOD[+fade]`) to a soft render
    (σ = 1e-4, γ = 1e-3) of it at `target_pose`, from `initial_pose` (4x4 each).

    **Returns:** `(result, renders)`: the `fitting.FitResult` and the renders it took (see
    the module docstring).
    """
    import dataclasses

    import optax

    import diffrast as dr
    import fitting as ft

    method, fade = parse_method(method)
    soft = dr.RenderSettings(mode="soft", sigma=1e-4, gamma=1e-3)
    out = dr.render(dataclasses.replace(scene, model=target_pose), soft)
    rgb = ft.losses.fade_to_background(out.rgb, out.alpha, soft.background) if fade else out.rgb
    targets = [ft.Target(rgb, mask=out.alpha)]
    initial = dataclasses.replace(scene, model=initial_pose)
    free = ft.Free(lambda s: s.model, ft.Rigid)
    anneal = list(ANNEAL)
    lm = ft.solvers.LevenbergMarquardt(rtol=1e-6, atol=1e-8)
    options = dict(patience=4, uncertainty=False)
    flat, pyramid = ft.LossConfig(fade=fade), ft.LossConfig(pyramid_levels=3, fade=fade)
    fit = {
        "lm-soft": lambda: ft.fit(initial, targets, free, lm, settings=soft, steps=40,
                                  loss=flat, **options),
        "lm-anneal": lambda: ft.fit(initial, targets, free, lm, settings=soft,
                                    schedule=anneal, loss=pyramid, **options),
        "lm-sigma": lambda: ft.fit(initial, targets, free, lm, settings=soft, schedule=anneal,
                                   loss=flat, **options),
        "lm-pyramid": lambda: ft.fit(initial, targets, free, lm, settings=soft, steps=40,
                                     loss=pyramid, **options),
        "lm-hard": lambda: ft.fit(initial, targets, free, lm,
                                  settings=dr.RenderSettings(mode="hard"), steps=40,
                                  loss=flat, **options),
        "adam": lambda: ft.fit(initial, targets, free, optax.adam(0.02), settings=soft,
                               schedule=[(s, g, 100) for s, g, _ in anneal], loss=pyramid,
                               patience=30, uncertainty=False),
    }.get(method)
    multistart = fit is None  # parse_method refused anything else
    if multistart:
        ms = multistart_options(method)
        result = ft.fit(initial, targets, free, lm, settings=soft, schedule=anneal,
                        loss=pyramid, **ms, **options)
    else:
        result = fit()
    per_step = RENDERS_PER_STEP["adam" if method == "adam" else "lm"]
    if not multistart:
        return result, per_step * result.steps
    steps = ms["start_steps"]
    steps = steps if isinstance(steps, tuple) else (steps,) * len(result.round_losses)
    # every round's starts (NaN: a start that did not reach that round), then the finalists
    starts = sum(int(np.sum(~np.isnan(losses))) * n * per_step
                 for losses, n in zip(result.round_losses, steps))
    return result, starts + per_step * sum(f.steps for f in result.finalists)
