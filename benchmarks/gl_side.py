"""The llvmpipe side of a case: Mesa llvmpipe (`llvmpipe.py`) timing the benchmark scene in
the same run, and the image agreement check of a hard case against it.

One `LlvmpipeRenderer` is built per (faces, size, radius) and reused; timings are cached per
(faces, size, batch, radius). A batch B is B frames one after another.
"""

from __future__ import annotations

import statistics

import numpy as np

import diffrast as dr

from . import llvmpipe as lp
from .scenes import (
    AMBIENT_INTENSITY,
    LIGHT_POSITION,
    MATERIAL,
    batch_eyes,
    camera,
    f32,
    model_matrix,
)


class LlvmpipeCache:
    """One `LlvmpipeRenderer` per (faces, size, radius); timings per (…, batch)."""

    def __init__(self, enabled: bool, repeats: int):
        self.enabled = enabled
        self.repeats = repeats
        self.renderers = {}
        self.timings = {}
        self.info = None
        self.reason = None
        if enabled:
            ok, msg = lp.available()
            if ok:
                self.info = lp.gl_info()
            else:
                self.enabled, self.reason = False, msg

    def _renderer(self, faces, size, radius, params, faces_arr):
        key = (faces, size, radius)
        if key not in self.renderers:
            v = np.asarray(params["vertices"])
            f = np.asarray(faces_arr)
            n = np.asarray(dr.vertex_normals(params["vertices"], faces_arr))
            self.renderers[key] = lp.LlvmpipeRenderer(
                vertices=v, faces=f, normals=n, model=np.asarray(model_matrix(params)),
                width=size, height=size, material=dict(MATERIAL),
                lights=lp.light_dicts(AMBIENT_INTENSITY, (1, 1, 1), LIGHT_POSITION, (1, 1, 1),
                                      1.0))
        return self.renderers[key]

    @staticmethod
    def _cameras(eyes, size):
        cams = [camera(f32(e), size) for e in eyes]
        return [np.asarray(c.view) for c in cams], [np.asarray(c.projection) for c in cams]

    def time(self, faces, size, batch, radius, params, faces_arr):
        if not self.enabled:
            return None
        key = (faces, size, batch, radius)
        if key not in self.timings:
            try:
                r = self._renderer(faces, size, radius, params, faces_arr)
                views, projs = self._cameras(batch_eyes(batch), size)
                times = r.time_frames(views, projs, repeats=max(self.repeats, 5), warmup=3)
                self.timings[key] = {"times_s": times, "min_s": min(times),
                                     "median_s": statistics.median(times),
                                     "frames": batch,
                                     "what": "uniforms + clear + draw + glFinish + RGBA32F "
                                             "readback, per batch (frames one after another)"}
            except Exception as exc:  # noqa: BLE001
                self.timings[key] = {"error": repr(exc)}
        return self.timings[key]

    def image(self, faces, size, radius, params, faces_arr):
        r = self._renderer(faces, size, radius, params, faces_arr)
        views, projs = self._cameras(batch_eyes(1), size)
        return r.render(views[0], projs[0]).copy()

    def release(self):
        for r in self.renderers.values():
            r.release()
        self.renderers.clear()


def agreement(rgb_dr, alpha_dr, rgba_gl) -> dict:
    """Coverage agreement and colour difference of diffrast hard vs llvmpipe (sanity check)."""
    m_dr = np.asarray(alpha_dr) > 0.5
    m_gl = rgba_gl[..., 3] > 0.5
    both = m_dr & m_gl
    diff = np.abs(np.asarray(rgb_dr, np.float64) - rgba_gl[..., :3])[both]
    return {"coverage_agreement": float(np.mean(m_dr == m_gl)),
            "covered_dr": int(m_dr.sum()), "covered_gl": int(m_gl.sum()),
            "rgb_absdiff_median": float(np.median(diff)) if diff.size else None,
            "rgb_absdiff_p99": float(np.quantile(diff, 0.99)) if diff.size else None}
