"""Small problems shared by several test files (one compiled program per worker process)."""

import functools

import numpy as np

import fitting as ft
from diffrast import scene_file as sf


@functools.lru_cache(maxsize=None)
def light_problem(size: int = 32):
    """`(space, objective)`: the built-in scene in hard mode, float32, `size`², free = the
    ambient intensity and the point light's position and intensity (5 values); the target
    is a black RGB placeholder (replace it with `objective.with_targets`)."""
    spec = sf.with_overrides(sf.default_scene(), width=size, height=size, mode="hard")
    space = ft.ParamSpace.create(ft.SceneBase.from_spec(spec), "light")
    objective = ft.Objective.create(space, [np.zeros((size, size, 3), np.float32)],
                                    ft.settings_from_spec(spec))
    return space, objective
