"""diffrast benchmark suite: one entry point, a printed table and a JSON file.

    python -m benchmarks.run [--quick] [--out benchmarks/results.json]
        [--sizes 64,128,256,512] [--faces 1280,5120,20480,81920,327680]
        [--modes hard,soft] [--sigmas 1e-4,1e-5] [--batch 1,8] [--repeats 5]
        [--max-slots 64M] [--llvmpipe | --no-llvmpipe] [--targets | --no-targets]
        [--fit] [--profile] [--write-results benchmarks/RESULTS.md]
    python -m benchmarks.run --from-json benchmarks/results.json --write-results RESULTS.md

The scene (PyTorch3D's shared benchmark meshes, see docs in benchmarks/README.md): an
ico-sphere (`dr.icosphere(n)`, n = 3..7 → 1,280 … 327,680 faces) of radius 1 at the origin,
a perspective camera at eye (0, 0, 3) looking at the origin, fov_y 45°, an ambient light plus
one point light at (2, 2, 2), Phong shading (per-pixel) with Phong specular, back-face culling.

For every (mode, faces, size, batch) the suite plans the fragment capacity on the host, then
times, separately, the forward pass (rgb + alpha) and the forward+backward pass
(`jax.value_and_grad` of a scalar image loss w.r.t. one pytree holding the vertices, the pose
(rotation vector + translation of the model matrix), the point light's position and the
material). Protocol: `jax.jit(f).lower(...).compile()` wall time is the compile time; then a
warm-up call, then ≥ 3 timed calls with `block_until_ready`; min and median are reported.
Memory: `compiled.memory_analysis()` (temp + argument + output bytes) and the process's peak
RSS above the RSS before the warm-up (`resource.getrusage`, after resetting the kernel's
high-water mark through /proc/self/clear_refs where allowed).
"""

from __future__ import annotations

import argparse
import datetime
import importlib
import json
import math
import os
import pathlib
import platform
import resource
import statistics
import sys
import time
import traceback

import numpy as np

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import diffrast as dr  # noqa: E402
from diffrast import transforms as tf  # noqa: E402

from . import llvmpipe as lp  # noqa: E402

SCHEMA = "diffrast-benchmarks/1"
F32 = jnp.float32

# ---------------------------------------------------------------------------------------------
# The benchmark scene
# ---------------------------------------------------------------------------------------------

FACES_TO_LEVEL = {20 * 4 ** n: n for n in range(0, 9)}
EYE = (0.0, 0.0, 3.0)
TARGET = (0.0, 0.0, 0.0)
UP = (0.0, 1.0, 0.0)
FOV_Y = 45.0
NEAR, FAR = 0.1, 100.0
LIGHT_POSITION = (2.0, 2.0, 2.0)
AMBIENT_INTENSITY = 1.0
MATERIAL = dict(color=(0.8, 0.6, 0.4), ka=0.2, kd=0.7, ks=0.4, shininess=32.0,
                specular="phong")
EPS = 1e-4                # soft coverage cut-off (RenderSettings default)
BACKGROUND_DEPTH = 1e-3   # SoftRas' background epsilon (RenderSettings default)
BATCH_EYE_OFFSET = 0.05   # batch item k looks from EYE + 0.05·(cos 2πk/B, sin 2πk/B, 0)

# The PyTorch3D CPU anchor for the standard soft scene (20,480 faces, 256², fwd+bwd):
# 71 s — a constant quoted in the issue, not measured here.
PYTORCH3D_CPU_FWD_BWD_S = 71.0
PYTORCH3D_CPU_SOURCE = ("the issue's PyTorch3D CPU figure: 71 s forward+backward for the "
                        "standard soft scene (quoted constant, not measured here)")

TARGETS = dict(
    hard_vs_llvmpipe=1.0,         # hard fwd+bwd ≤ 1.0 × llvmpipe forward (same run)
    soft_fwd_bwd_s=0.150,         # soft (σ = γ = 1e-4) fwd+bwd ≤ 150 ms
    soft_speedup_vs_pytorch3d=100.0,
    soft_peak_memory_bytes=500e6,  # ≤ 500 MB (10^6 bytes)
    slope=1.0,                    # log-log slope of time vs faces / vs covered pixels
    compile_s=10.0,
    traces=1,
    pose_fit_s=3.0,
)

FULL = dict(sizes=[64, 128, 256, 512], faces=[1280, 5120, 20480, 81920, 327680],
            modes=["hard", "soft"], sigmas=[1e-4, 1e-5], batch=[1, 8], repeats=5)
QUICK = dict(sizes=[64, 128], faces=[1280, 5120], modes=["hard", "soft"], sigmas=[1e-4],
             batch=[1], repeats=3)
COVERAGE_RADII = (0.25, 0.5, 0.75, 1.0)
# --fit: a pose refinement of a few degrees / centimetres (a wider start leaves the soft
# basin at 128² and LM stalls; that is a property of the problem, not of the timing).
POSE_DELTA_TRUE = (0.036, -0.03, 0.024, 0.015, -0.012, 0.018)
FIT_MAX_STEPS = 40


def f32(x):
    return jnp.asarray(x, F32)


def lights_rest_default():
    """The light parameters that are not optimised (array leaves, so changing them never
    recompiles)."""
    return dict(ambient_color=f32((1.0, 1.0, 1.0)), ambient_intensity=f32(AMBIENT_INTENSITY),
                point_color=f32((1.0, 1.0, 1.0)), point_intensity=f32(1.0),
                point_attenuation=f32((1.0, 0.0, 0.0)))


def material_default(**over):
    m = dict(MATERIAL, **over)
    spec = m.pop("specular")
    return dr.Material(**{k: f32(v) for k, v in m.items()}, specular=spec)


def make_params(faces: int, radius: float = 1.0):
    """(params, faces array): the differentiable pytree and the (non-differentiable) faces."""
    if faces not in FACES_TO_LEVEL:
        raise ValueError(f"--faces must be 20·4^n (1280, 5120, 20480, 81920, 327680, ...); "
                         f"got {faces}")
    mesh = dr.icosphere(FACES_TO_LEVEL[faces], radius, dtype=F32)
    params = dict(vertices=mesh.vertices, rotvec=f32(np.zeros(3)),
                  translation=f32(np.zeros(3)), light_position=f32(LIGHT_POSITION),
                  material=material_default())
    return params, mesh.faces


def model_matrix(params):
    """Pose: `T(translation) · R(rotvec)` (the exponential map of the rotation vector)."""
    return tf.translate(params["translation"]) @ tf.rotation_from_rotvec(params["rotvec"])


def build_scene(params, faces, eye, lights_rest, size: int) -> dr.Scene:
    mesh = dr.Mesh(vertices=params["vertices"], faces=faces)  # normals recomputed (diff.)
    cam = dr.Camera.look_at(eye, f32(TARGET), f32(UP), fov_y=FOV_Y, near=NEAR, far=FAR,
                            width=size, height=size)
    lights = (dr.AmbientLight(lights_rest["ambient_color"], lights_rest["ambient_intensity"]),
              dr.PointLight(params["light_position"], lights_rest["point_color"],
                            lights_rest["point_intensity"], lights_rest["point_attenuation"]))
    return dr.Scene(mesh, cam, lights, params["material"], model_matrix(params))


def make_settings(mode: str, sigma: float | None, capacity: int | None, gamma=None,
                  background=(0.0, 0.0, 0.0)) -> dr.RenderSettings:
    s = 1e-4 if sigma is None else sigma
    g = s if gamma is None else gamma
    return dr.RenderSettings(mode=mode, shading="phong", sigma=f32(s), gamma=f32(g),
                             eps=f32(EPS), background=f32(background),
                             background_depth=f32(BACKGROUND_DEPTH), cull_backfaces=True,
                             capacity=capacity)


def batch_eyes(batch: int) -> np.ndarray:
    if batch == 1:
        return np.asarray([EYE], np.float32)
    a = 2 * np.pi * np.arange(batch) / batch
    e = np.stack([BATCH_EYE_OFFSET * np.cos(a), BATCH_EYE_OFFSET * np.sin(a),
                  np.zeros(batch)], -1) + np.asarray(EYE)
    return e.astype(np.float32)


BATCH_METHODS = ("map", "vmap")


def make_functions(size: int, batch: int, counter: list | None = None, method: str = "map"):
    """`(images, value_and_grad(loss))`; images → (rgb [B H W 3], alpha [B H W]).

    A batch (B > 1) is rendered with `jax.lax.map` over the eyes (`method="map"`, one image
    after another inside one compiled program: the per-image cost, the recommended way on
    CPU) or with `jax.vmap` (`method="vmap"`, vectorised; see RESULTS.md for how XLA:CPU
    scales it).
    """
    if method not in BATCH_METHODS:
        raise ValueError(f"method must be one of {BATCH_METHODS}; got {method!r}")

    def images(params, eyes, faces, lights_rest, settings):
        if counter is not None:
            counter[0] += 1  # Python side effect: runs once per trace

        def one(eye):
            out = dr.render(build_scene(params, faces, eye, lights_rest, size), settings)
            return out.rgb, out.alpha

        if batch == 1:
            rgb, alpha = one(eyes[0])
            return rgb[None], alpha[None]
        if method == "map":
            # Hard mode: recomputing an image in the backward is cheaper than stacking its
            # residuals per batch item (measured, standard scene ×8: fwd+bwd 1.0 → 0.6 s,
            # 420 → 52 MB). The soft pass already checkpoints its own scan; an outer
            # checkpoint would only add a forward (5.1 → 6.2 s).
            return jax.lax.map(jax.checkpoint(one) if settings.mode == "hard" else one, eyes)
        return jax.vmap(one)(eyes)

    def loss(params, eyes, faces, lights_rest, settings, target_rgb, target_alpha):
        rgb, alpha = images(params, eyes, faces, lights_rest, settings)
        return jnp.mean((rgb - target_rgb) ** 2) + jnp.mean((alpha - target_alpha) ** 2)

    return images, jax.value_and_grad(loss)


def _render_module():
    return importlib.import_module("diffrast.render")


def plan(params, faces, eyes, size, mode, sigma, lights_rest):
    """Host-side planning: (capacity per image, fragments needed per image [max over batch])."""
    rm = _render_module()
    settings = make_settings(mode, sigma, None)
    caps, needed = [], []
    for eye in eyes:
        scene = build_scene(params, faces, f32(eye), lights_rest, size)
        caps.append(dr.plan_capacity(scene, settings))
        needed.append(float(rm._fragments_needed(scene, settings)))
    return max(caps), max(needed)


# ---------------------------------------------------------------------------------------------
# Measurement helpers
# ---------------------------------------------------------------------------------------------

_COMPILES = [0]


def _on_event(event, duration, **_):
    if event == "/jax/core/compile/backend_compile_duration":
        _COMPILES[0] += 1


_LISTENING = [False]


def backend_compiles() -> int:
    """XLA backend compilations so far in this process (via jax.monitoring)."""
    if not _LISTENING[0]:
        jax.monitoring.register_event_duration_secs_listener(_on_event)
        _LISTENING[0] = True
    return _COMPILES[0]


def _rss_bytes() -> int:
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except OSError:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def _reset_peak_rss() -> bool:
    """Reset the kernel's RSS high-water mark (Linux ≥ 4.0); False where not permitted."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


class PeakRSS:
    """Peak RSS above the RSS at entry, from `resource.getrusage(RUSAGE_SELF).ru_maxrss`.

    With a reset high-water mark this is the peak of the block itself; otherwise (reset not
    permitted) it is only the growth of the process's all-time peak (`method` says which).
    """

    def __enter__(self):
        self.reset = _reset_peak_rss()
        self.base = _rss_bytes() if self.reset else \
            resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
        return self

    def __exit__(self, *exc):
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
        self.delta = max(0, peak - self.base)
        self.method = "getrusage after clear_refs reset" if self.reset else \
            "getrusage high-water growth (reset not permitted)"


def memory_of(compiled) -> dict:
    try:
        ma = compiled.memory_analysis()
    except Exception as exc:  # noqa: BLE001
        return {"error": repr(exc)}
    if ma is None:
        return {"error": "memory_analysis() returned None"}
    d = {k: int(getattr(ma, f"{k}_size_in_bytes", 0) or 0)
         for k in ("temp", "argument", "output", "alias", "generated_code")}
    d["total_bytes"] = d["temp"] + d["argument"] + d["output"]
    return d


def compile_fn(fn, args) -> tuple:
    t0 = time.perf_counter()
    lowered = jax.jit(fn).lower(*args)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    return compiled, {"compile_s": t2 - t0, "lower_s": t1 - t0, "xla_compile_s": t2 - t1}


def time_compiled(compiled, args, repeats: int) -> tuple[dict, object]:
    """Warm-up, then `repeats` timed calls (≥ 3 unless `repeats` < 3 was asked for)."""
    with PeakRSS() as rss:
        t0 = time.perf_counter()
        out = jax.block_until_ready(compiled(*args))
        warm = time.perf_counter() - t0
        n = repeats if warm < 5.0 else min(repeats, 3)  # protocol minimum for slow cases
        times = []
        for _ in range(n):
            t0 = time.perf_counter()
            jax.block_until_ready(compiled(*args))
            times.append(time.perf_counter() - t0)
    return {"warmup_s": warm, "times_s": times, "min_s": min(times),
            "median_s": statistics.median(times), "repeats": n,
            "rss_peak_delta_bytes": int(rss.delta), "rss_method": rss.method}, out


def loglog_slope(xs, ys):
    xs, ys = np.asarray(xs, float), np.asarray(ys, float)
    ok = (xs > 0) & (ys > 0)
    if ok.sum() < 2:
        return None
    return float(np.polyfit(np.log(xs[ok]), np.log(ys[ok]), 1)[0])


# ---------------------------------------------------------------------------------------------
# llvmpipe side-by-side
# ---------------------------------------------------------------------------------------------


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
        cams = [dr.Camera.look_at(f32(e), f32(TARGET), f32(UP), fov_y=FOV_Y, near=NEAR,
                                  far=FAR, width=size, height=size) for e in eyes]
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


# ---------------------------------------------------------------------------------------------
# One case
# ---------------------------------------------------------------------------------------------


def mode_label(mode, sigma):
    return "hard" if mode == "hard" else f"soft({sigma:g})"


def case_id(mode, sigma, faces, size, batch, radius=1.0, kind="grid", method="map"):
    rid = "" if radius == 1.0 else f"-r{radius:g}"
    bm = "" if batch == 1 else f"-{method}"
    return f"{kind}:{mode_label(mode, sigma)}-F{faces}-S{size}-B{batch}{bm}{rid}"


def case_key(mode, sigma, faces, size, batch, radius=1.0, method="map"):
    """Runner cache key; the batch method only distinguishes batches (B > 1)."""
    return (mode, sigma if mode == "soft" else None, faces, size, batch, radius,
            "" if batch == 1 else method)


class Runner:
    def __init__(self, args, log=print):
        self.args = args
        self.log = log
        self.cases = {}
        self.gl = LlvmpipeCache(args.llvmpipe, args.repeats)

    def case(self, mode, sigma, faces, size, batch, radius=1.0, kind="grid",
             what=("fwd", "fwd_bwd")):
        """Measure one configuration (cached by its parameters)."""
        method = self.args.batch_method
        key = case_key(mode, sigma, faces, size, batch, radius, method)
        if key in self.cases:
            c = self.cases[key]
            if all(w in c or c["status"] != "ok" for w in what):
                return c
        else:
            c = self.cases[key] = {
                "id": case_id(mode, sigma, faces, size, batch, radius, kind, method),
                "kind": kind,
                "mode": mode, "sigma": sigma if mode == "soft" else None,
                "gamma": sigma if mode == "soft" else None, "faces": faces,
                "subdivisions": FACES_TO_LEVEL.get(faces), "size": size, "batch": batch,
                "batch_method": None if batch == 1 else method,
                "radius": radius, "status": "pending"}
        try:
            self._measure(c, what)
        except Exception as exc:  # noqa: BLE001
            c["status"] = "error"
            c["reason"] = f"{type(exc).__name__}: {exc}"[:2000]
            c["traceback"] = traceback.format_exc()[-4000:]
            self.log(f"  ERROR {c['id']}: {c['reason'][:300]}")
        return c

    def _measure(self, c, what):
        a = self.args
        mode, sigma, faces, size, batch, radius = (c["mode"], c["sigma"], c["faces"], c["size"],
                                                   c["batch"], c["radius"])
        params, faces_arr = make_params(faces, radius)
        lights_rest = lights_rest_default()
        eyes = batch_eyes(batch)
        if "capacity" not in c:
            cap, needed = plan(params, faces_arr, eyes, size, mode, sigma, lights_rest)
            c.update(capacity=cap, fragments_needed=needed, slots_total=cap * batch)
        if c["slots_total"] > a.max_slots:
            c["status"] = "skipped"
            c["reason"] = (f"planned fragment capacity {c['capacity']:,} slots × batch {batch} "
                           f"= {c['slots_total']:,} > --max-slots {a.max_slots:,}")
            self.log(f"  skip {c['id']}: {c['reason']}")
            return
        settings = make_settings(mode, sigma, c["capacity"])
        images, fwd_bwd = make_functions(size, batch, method=c["batch_method"] or "map")
        t_rgb = jnp.full((batch, size, size, 3), 0.5, F32)
        t_alpha = jnp.full((batch, size, size), 0.5, F32)
        eyes_j = f32(eyes)
        fargs = (params, eyes_j, faces_arr, lights_rest, settings)
        if "fwd" in what and "fwd" not in c:
            compiled, ct = compile_fn(images, fargs)
            tm, out = time_compiled(compiled, fargs, a.repeats)
            c["fwd"] = dict(ct, **tm, memory=memory_of(compiled))
            rgb, alpha = (np.asarray(x[0]) for x in out)
            c["covered_pixels"] = int((alpha > 0.5).sum())
            del compiled
            if mode == "hard" and batch == 1 and self.gl.enabled:
                try:
                    img = self.gl.image(faces, size, radius, params, faces_arr)
                    c["agreement_vs_llvmpipe"] = agreement(rgb, alpha, img)
                except Exception as exc:  # noqa: BLE001
                    c["agreement_vs_llvmpipe"] = {"error": repr(exc)}
        if "fwd_bwd" in what and "fwd_bwd" not in c:
            bargs = fargs + (t_rgb, t_alpha)
            compiled, ct = compile_fn(fwd_bwd, bargs)
            tm, _ = time_compiled(compiled, bargs, a.repeats)
            c["fwd_bwd"] = dict(ct, **tm, memory=memory_of(compiled))
            del compiled
        g = self.gl.time(faces, size, batch, radius, params, faces_arr)
        if g is not None:
            c["llvmpipe"] = g
            if "min_s" in g:
                c["ratio_vs_llvmpipe"] = {
                    k: c[k]["min_s"] / g["min_s"] for k in ("fwd", "fwd_bwd") if k in c}
        c["status"] = "ok"
        c["measured"] = {"date": datetime.datetime.now(datetime.timezone.utc).isoformat(
            timespec="seconds"), "commit": git_commit()}
        self.log(format_row(c))


# ---------------------------------------------------------------------------------------------
# Table
# ---------------------------------------------------------------------------------------------

COLUMNS = ("case", "frags", "fwd min/med ms", "f+b min/med ms", "compile f/f+b s",
           "mem f+b MB", "rss f+b MB", "gl ms", "fwd/gl", "f+b/gl")


def _ms(d, k="min_s"):
    return f"{1e3 * d[k]:.1f}" if d and k in d else "-"


def batch_method_of(c) -> str | None:
    """A case's batch method; batches measured before it was recorded used vmap."""
    return c.get("batch_method") or (None if c["batch"] == 1 else "vmap")


def _batch_label(c) -> str:
    return str(c["batch"]) if c["batch"] == 1 else f"{c['batch']} ({batch_method_of(c)})"


def format_row(c) -> str:
    if c["status"] != "ok":
        return f"{c['id']:<40} {c['status']}: {c.get('reason', '')}"
    f, b, g = c.get("fwd"), c.get("fwd_bwd"), c.get("llvmpipe")
    r = c.get("ratio_vs_llvmpipe", {})
    mem = b["memory"].get("total_bytes") if b else None
    cols = [
        f"{c['id']:<40}",
        f"{c['fragments_needed'] / 1e6:6.2f}M",
        f"{_ms(f)}/{_ms(f, 'median_s')}" if f else "-",
        f"{_ms(b)}/{_ms(b, 'median_s')}" if b else "-",
        f"{f['compile_s']:.1f}/" if f else "-/",
        f"{b['compile_s']:.1f}" if b else "-",
        f"{mem / 1e6:.0f}" if mem is not None else "-",
        f"{b['rss_peak_delta_bytes'] / 1e6:.0f}" if b else "-",
        _ms(g) if g else "-",
        f"{r['fwd']:.2f}" if "fwd" in r else "-",
        f"{r['fwd_bwd']:.2f}" if "fwd_bwd" in r else "-",
    ]
    return " ".join([cols[0], cols[1], f"{cols[2]:>14}", f"{cols[3]:>15}",
                     f"{cols[4] + cols[5]:>11}",
                     f"{cols[6]:>6}", f"{cols[7]:>6}", f"{cols[8]:>7}", f"{cols[9]:>6}",
                     f"{cols[10]:>6}"])


def header() -> str:
    return (f"{'case':<40} {'frags':>7} {'fwd min/med ms':>14} {'f+b min/med ms':>15} "
            f"{'compile f/f+b':>11} {'MB f+b':>6} {'RSS MB':>6} {'gl ms':>7} {'fwd/gl':>6} "
            f"{'f+b/gl':>6}")


# ---------------------------------------------------------------------------------------------
# Targets, recompiles, fits, profile
# ---------------------------------------------------------------------------------------------


def recompile_check(size: int, faces: int, mode: str = "soft") -> dict:
    """Trace count of one jitted fwd+bwd function across changes of σ, γ, lights, materials.

    Capacity is planned once at the largest σ used (σ only shrinks afterwards).
    """
    counter = [0]
    images, fwd_bwd = make_functions(size, 1, counter)
    f = jax.jit(fwd_bwd)
    params, faces_arr = make_params(faces)
    lr = lights_rest_default()
    eyes = f32(batch_eyes(1))
    cap, _ = plan(params, faces_arr, np.asarray(eyes), size, mode, 1e-4, lr)
    t_rgb = jnp.full((1, size, size, 3), 0.5, F32)
    t_alpha = jnp.full((1, size, size), 0.5, F32)

    def with_(d, **kw):
        return dict(d, **{k: f32(v) for k, v in kw.items()})

    variations = [
        ("base", params, lr, make_settings(mode, 1e-4, cap)),
        ("sigma 5e-5", params, lr, make_settings(mode, 5e-5, cap, gamma=1e-4)),
        ("gamma 3e-5", params, lr, make_settings(mode, 5e-5, cap, gamma=3e-5)),
        ("sigma=gamma 1e-5", params, lr, make_settings(mode, 1e-5, cap)),
        ("background", params, lr, make_settings(mode, 1e-5, cap, background=(0.1, 0.2, 0.3))),
        ("light position", with_(params, light_position=(1.0, 3.0, 2.0)), lr,
         make_settings(mode, 1e-4, cap)),
        ("light colour+intensity", params, with_(lr, point_color=(1.0, 0.9, 0.8),
                                                  point_intensity=0.7),
         make_settings(mode, 1e-4, cap)),
        ("ambient", params, with_(lr, ambient_intensity=0.4), make_settings(mode, 1e-4, cap)),
        ("material kd/ks/ns", dict(params, material=material_default(kd=0.5, ks=0.2,
                                                                     shininess=8.0)), lr,
         make_settings(mode, 1e-4, cap)),
        ("material colour", dict(params, material=material_default(color=(0.2, 0.5, 0.9))),
         lr, make_settings(mode, 1e-4, cap)),
    ]
    compiles0 = backend_compiles()
    log = []
    after_first = None
    for name, p, l, s in variations:
        jax.block_until_ready(f(p, eyes, faces_arr, l, s, t_rgb, t_alpha))
        log.append({"change": name, "traces": counter[0]})
        if after_first is None:
            after_first = backend_compiles()
    res = {"mode": mode, "faces": faces, "size": size, "capacity": cap,
           "changes": [v[0] for v in variations], "traces": counter[0],
           "backend_compiles_after_first_call": backend_compiles() - after_first,
           "backend_compiles_first_call": after_first - compiles0, "log": log}
    # Informational: eager dr.render (capacity=None → planned per call, rounded to a power of
    # two) across σ values: every new capacity bucket is a new XLA executable.
    try:
        scene = build_scene(params, faces_arr, eyes[0], lr, size)
        eager = []
        for s in (1e-4, 5e-5, 2e-5, 1e-5):
            c0 = backend_compiles()
            st = make_settings(mode, s, None)
            jax.block_until_ready(dr.render(scene, st).rgb)
            eager.append({"sigma": s, "planned_capacity": dr.plan_capacity(scene, st),
                          "backend_compiles": backend_compiles() - c0})
        res["eager_render_sigma_sweep"] = eager
    except Exception as exc:  # noqa: BLE001
        res["eager_render_sigma_sweep"] = {"error": repr(exc)}
    return res


def _target(name, description, value, target, unit, passed, detail=None):
    return {"name": name, "description": description, "value": value, "target": target,
            "unit": unit, "passed": passed, "detail": detail}


def evaluate_targets(runner: Runner, results: dict) -> list:
    a = runner.args
    F, S = a.std_faces, a.std_size
    out = []
    hard = runner.cases.get(case_key("hard", None, F, S, 1))
    soft = runner.cases.get(case_key("soft", 1e-4, F, S, 1))
    std = f"{F:,} faces, {S}², batch 1"

    def ok(c, k):
        return c is not None and c.get("status") == "ok" and k in c

    # 1. hard fwd+bwd vs llvmpipe forward
    if ok(hard, "fwd_bwd") and "min_s" in (hard.get("llvmpipe") or {}):
        v = hard["fwd_bwd"]["min_s"] / hard["llvmpipe"]["min_s"]
        out.append(_target("hard_fwd_bwd_vs_llvmpipe",
                           f"hard fwd+bwd ≤ {TARGETS['hard_vs_llvmpipe']}× llvmpipe forward "
                           f"({std})",
                           v, TARGETS["hard_vs_llvmpipe"], "×", v <= TARGETS["hard_vs_llvmpipe"],
                           {"diffrast_fwd_bwd_min_s": hard["fwd_bwd"]["min_s"],
                            "llvmpipe_fwd_min_s": hard["llvmpipe"]["min_s"]}))
    else:
        out.append(_target("hard_fwd_bwd_vs_llvmpipe", f"hard fwd+bwd ≤ 1.0× llvmpipe forward "
                           f"({std})", None, 1.0, "×", None,
                           "not measured" + ("" if runner.gl.enabled else
                                             f" (llvmpipe unavailable: {runner.gl.reason})")))
    # 2-4. soft standard case
    if ok(soft, "fwd_bwd"):
        t = soft["fwd_bwd"]["min_s"]
        out.append(_target("soft_fwd_bwd_time", f"soft (σ=γ=1e-4) fwd+bwd ≤ 150 ms ({std})",
                           t * 1e3, TARGETS["soft_fwd_bwd_s"] * 1e3, "ms",
                           t <= TARGETS["soft_fwd_bwd_s"],
                           {"median_ms": soft["fwd_bwd"]["median_s"] * 1e3}))
        sp = PYTORCH3D_CPU_FWD_BWD_S / t
        out.append(_target("soft_vs_pytorch3d_cpu",
                           f"soft fwd+bwd ≥ 100× faster than PyTorch3D CPU "
                           f"({PYTORCH3D_CPU_FWD_BWD_S:g} s)", sp,
                           TARGETS["soft_speedup_vs_pytorch3d"], "×",
                           sp >= TARGETS["soft_speedup_vs_pytorch3d"],
                           {"source": PYTORCH3D_CPU_SOURCE}))
        m = soft["fwd_bwd"]["memory"].get("total_bytes")
        r = soft["fwd_bwd"]["rss_peak_delta_bytes"]
        peak = max(m or 0, r or 0)
        out.append(_target("soft_peak_memory",
                           "soft fwd+bwd peak memory ≤ 500 MB (max of compiled "
                           "temp+arg+out and RSS peak delta)", peak / 1e6,
                           TARGETS["soft_peak_memory_bytes"] / 1e6, "MB",
                           peak <= TARGETS["soft_peak_memory_bytes"],
                           {"compiled_total_MB": (m or 0) / 1e6, "rss_peak_delta_MB": r / 1e6,
                            "rss_method": soft["fwd_bwd"].get("rss_method")}))
    else:
        for n, d, u in (("soft_fwd_bwd_time", "soft fwd+bwd ≤ 150 ms", "ms"),
                        ("soft_vs_pytorch3d_cpu", "soft ≥ 100× faster than PyTorch3D CPU", "×"),
                        ("soft_peak_memory", "soft fwd+bwd peak memory ≤ 500 MB", "MB")):
            out.append(_target(n, f"{d} ({std})", None, None, u, None, "not measured"))
    # 5. time vs faces at fixed coverage (S², batch 1, radius 1)
    scaling = results.setdefault("scaling", {})
    fs = scaling["faces"] = {}
    for (mode, sigma, faces, size, batch, radius, _), c in sorted(runner.cases.items(),
                                                                key=lambda kv: str(kv[0])):
        if size == S and batch == 1 and radius == 1.0 and c["status"] == "ok":
            for k in ("fwd", "fwd_bwd"):
                if k in c:
                    fs.setdefault(f"{mode_label(mode, sigma)} {k}", []).append(
                        (faces, c[k]["min_s"]))
    for label in list(fs):
        pts = sorted(fs[label])
        fs[label] = {"points": pts, "slope": loglog_slope(*zip(*pts)) if len(pts) > 1 else None}
    for label, d in sorted(fs.items()):
        if label.endswith("fwd_bwd"):
            s = d["slope"]
            out.append(_target(f"faces_slope[{label}]", f"log-log slope of {label} time vs faces "
                               f"at {S}², fixed coverage ≤ 1.0", s, TARGETS["slope"], "",
                               None if s is None else s <= TARGETS["slope"],
                               {"faces": [p[0] for p in d["points"]]}))
    if not any(t["name"].startswith("faces_slope") for t in out):
        out.append(_target("faces_slope", "time vs faces slope ≤ 1.0", None, 1.0, "", None,
                           f"not measured (needs ≥ 2 face counts at {S}²)"))
    # 6. time vs covered pixels (radius sweep at fixed faces)
    cs = scaling["coverage"] = {}
    for (mode, sigma, faces, size, batch, radius, _), c in runner.cases.items():
        if faces == F and size == S and batch == 1 and c["status"] == "ok" and "fwd_bwd" in c \
                and "covered_pixels" in c:
            cs.setdefault(mode_label(mode, sigma), []).append(
                (radius, c["covered_pixels"], c["fwd_bwd"]["min_s"]))
    for label in list(cs):
        pts = sorted(cs[label])
        slope = loglog_slope([p[1] for p in pts], [p[2] for p in pts]) if len(pts) > 1 else None
        cs[label] = {"points": pts, "slope": slope}
        if len(pts) > 1:
            out.append(_target(f"coverage_slope[{label} fwd_bwd]",
                               f"log-log slope of {label} fwd+bwd time vs covered pixels "
                               f"({F:,} faces, {S}², radius sweep) ≤ 1.0", slope,
                               TARGETS["slope"], "", slope <= TARGETS["slope"],
                               {"radius, covered px, s": pts}))
    if not any(t["name"].startswith("coverage_slope") for t in out):
        out.append(_target("coverage_slope", "time vs covered pixels slope ≤ 1.0", None, 1.0,
                           "", None, "not measured (run with --targets)"))
    # 7. compile time
    comp = {}
    for lab, c in (("hard", hard), ("soft(1e-4)", soft)):
        for k in ("fwd", "fwd_bwd"):
            if ok(c, k):
                comp[f"{lab} {k}"] = c[k]["compile_s"]
    if comp:
        worst = max(comp.values())
        out.append(_target("compile_time", f"compile ≤ 10 s (worst of the standard cases, {std})",
                           worst, TARGETS["compile_s"], "s", worst <= TARGETS["compile_s"], comp))
    else:
        out.append(_target("compile_time", "compile ≤ 10 s", None, 10.0, "s", None,
                           "not measured"))
    # 8. recompiles
    rc = results.get("recompile")
    if rc and "traces" in rc:
        out.append(_target("no_recompiles",
                           "changing σ, γ, lights or materials never recompiles (traces of "
                           "one jitted fwd+bwd)", rc["traces"], TARGETS["traces"], "traces",
                           rc["traces"] == 1 and rc["backend_compiles_after_first_call"] == 0,
                           {"changes": rc["changes"],
                            "backend_compiles_after_first_call":
                                rc["backend_compiles_after_first_call"]}))
    else:
        out.append(_target("no_recompiles", "changing σ, γ, lights or materials never "
                           "recompiles", None, 1, "traces", None,
                           (rc or {}).get("error", "not measured (run with --targets)")))
    # 9. fit
    fit = results.get("fit")
    if fit and "pose" in fit and "wall_s_including_compile" in fit["pose"]:
        w = fit["pose"]["wall_s_including_compile"]
        out.append(_target("pose_fit_time", "6-DoF pose fit at 128² ≤ 3 s wall (incl. "
                           "compile), converged", w, TARGETS["pose_fit_s"], "s",
                           w <= TARGETS["pose_fit_s"] and fit["pose"]["converged"],
                           {k: fit["pose"].get(k) for k in ("warm_wall_s", "steps", "converged",
                                                            "final_rotation_error_rad",
                                                            "final_translation_error")}))
    else:
        out.append(_target("pose_fit_time", "6-DoF pose fit at 128² ≤ 3 s wall (incl. compile)",
                           None, 3.0, "s", None,
                           (fit or {}).get("error", "not measured (run with --fit)")))
    return out


FITTING_API = ("SceneBase", "ParamSpace", "Objective", "fit", "render_views", "synthetic",
               "trace_count")


def fit_benchmarks(log=print, size: int = 128, steps: int | None = None) -> dict:
    """The main job, timed: a 6-DoF pose fit and a light+material fit at `size`².

    With the `fitting` package (its `SceneBase` / `ParamSpace` / `Objective` / `fit` API) the
    fits run through it, as a user would; otherwise they are timed directly with optimistix
    Levenberg–Marquardt over `dr.render` (`_fit_direct`).
    """
    steps = FIT_MAX_STEPS if steps is None else steps
    try:
        import fitting
        public = sorted(n for n in dir(fitting) if not n.startswith("_"))
        missing = [n for n in FITTING_API if not hasattr(fitting, n)]
        info = {"importable": True, "public_api": public, "missing": missing}
    except Exception as exc:  # noqa: BLE001
        fitting, info = None, {"importable": False, "error": repr(exc), "missing": None}
    if fitting is not None and not info["missing"]:
        info["used"] = True
        res = _fit_with_package(fitting, size, steps, log)
    else:
        info["used"] = False
        info["note"] = "timed directly with optimistix LM (no usable fitting API)"
        res = _fit_direct(log, size, steps)
    res["fitting_package"] = info
    return res


# The fitting package's own pose problem (examples/fit_pose.py), at the benchmark's size.
FIT_POSE_DEGREES = 20.0
FIT_POSE_SHIFT = (0.13, -0.09, 0.09)
FIT_SOFT = (3e-4, 1e-3)  # σ, γ of examples/fit_pose.py


def _fit_with_package(ft, size: int, steps: int, log) -> dict:
    import dataclasses

    from diffrast import scene_file as sf

    res = {}

    def run_fit(objective, y_init, **kw):
        t0 = time.perf_counter()
        result = ft.fit(objective, solver="lm", steps=steps, y0=y_init, uncertainty=False,
                        progress=False, frame_every=0, **kw)
        return result, time.perf_counter() - t0

    # --- pose: fitting.ParamSpace "pose" (SE(3), M = M0·exp(δ)), soft -----------------------
    try:
        t_start = time.perf_counter()
        traces0 = ft.trace_count()
        spec = sf.with_overrides(sf.default_scene(), width=size, height=size, mode="soft")
        spec = dataclasses.replace(spec, render=dataclasses.replace(
            spec.render, sigma=FIT_SOFT[0], gamma=FIT_SOFT[1]))
        base = ft.SceneBase.from_spec(spec)
        space = ft.ParamSpace.create(base, "pose")
        pose_true = np.asarray(base.pose)
        pose_init = ft.synthetic.perturb_pose(pose_true, FIT_POSE_DEGREES, shift=FIT_POSE_SHIFT)
        y_init = np.asarray(space.inverse({"pose": pose_init}))
        _, settings = sf.build_scene(spec)
        objective = ft.Objective.create(space, None, settings, pyramid_levels=3)
        targets = ft.render_views(objective, space.y0())
        objective = objective.with_targets(targets).replan(np.stack([space.y0(), y_init]))
        setup_s = time.perf_counter() - t_start
        result, fit_s = run_fit(objective, y_init, patience=4)
        wall = time.perf_counter() - t_start
        traces1 = ft.trace_count()
        result2, warm = run_fit(objective, y_init, patience=4)
        deg, dist = ft.synthetic.pose_error(np.asarray(space.values(result.y)["pose"]),
                                            pose_true)
        deg0, dist0 = ft.synthetic.pose_error(pose_init, pose_true)
        res["pose"] = {
            "what": f"fitting.fit(solver='lm') of ParamSpace 'pose' (6-DoF, M = M0·exp(δ)), "
                    f"default scene at {size}², soft σ={FIT_SOFT[0]:g} γ={FIT_SOFT[1]:g}, "
                    f"pyramid 3, start {FIT_POSE_DEGREES:g}° + shift {FIT_POSE_SHIFT}, "
                    f"max {steps} steps (examples/fit_pose.py's problem)",
            "wall_s_including_compile": wall, "setup_s": setup_s, "fit_s": fit_s,
            "warm_wall_s": warm, "steps": int(result.steps),
            "warm_s_per_step": warm / max(int(result2.steps), 1),
            "stopped": result.stopped, "result": str(result.result),
            "traces_first_fit": traces1 - traces0,
            "traces_warm_fit": ft.trace_count() - traces1,
            "initial_rotation_error_deg": deg0, "initial_translation_error": dist0,
            "final_rotation_error_deg": deg, "final_translation_error": dist,
            "final_rotation_error_rad": math.radians(deg),
            "converged": bool(deg < 1.0 and dist < 0.01),
            "capacity": objective.settings.capacity}
        log(f"  pose fit (fitting): {wall:.2f} s incl. compile, {warm:.2f} s warm, "
            f"{result.steps} steps, error {deg:.2g}° / {dist:.2g}")
    except Exception as exc:  # noqa: BLE001
        res["pose"] = {"error": f"{type(exc).__name__}: {exc}"[:2000],
                       "traceback": traceback.format_exc()[-3000:]}
        log(f"  pose fit failed: {exc!r}"[:300])

    # --- light + material: point-light position + ka, kd, ks, shininess, hard --------------
    try:
        t_start = time.perf_counter()
        spec = sf.with_overrides(sf.default_scene(), width=size, height=size, mode="hard")
        base = ft.SceneBase.from_spec(spec)
        space = ft.ParamSpace.create(base, "light[1].position,material")
        init = {"light[1].position": (2.0, 3.0, 4.0), "material.ka": 0.25,
                "material.kd": 0.45, "material.ks": 0.15, "material.shininess": 12.0}
        y_init = np.asarray(space.inverse(init))
        _, settings = sf.build_scene(spec)
        objective = ft.Objective.create(space, None, settings)
        targets = ft.render_views(objective, space.y0())
        objective = objective.with_targets(targets).replan(np.stack([space.y0(), y_init]))
        result, fit_s = run_fit(objective, y_init, patience=8)
        wall = time.perf_counter() - t_start
        _, warm = run_fit(objective, y_init, patience=8)
        truth = result.values(np.zeros(space.size))
        errs = {k: abs(v - truth[k]) / max(abs(truth[k]), 1e-12)
                for k, v in result.values().items()}
        res["light_material"] = {
            "what": f"fitting.fit(solver='lm') of 'light[1].position,material' (7 parameters), "
                    f"default scene at {size}², hard, max {steps} steps",
            "wall_s_including_compile": wall, "fit_s": fit_s, "warm_wall_s": warm,
            "steps": int(result.steps), "stopped": result.stopped,
            "result": str(result.result), "final_rel_errors": errs,
            "converged": bool(max(errs.values()) < 1e-3)}
        log(f"  light+material fit (fitting): {wall:.2f} s incl. compile, {warm:.2f} s warm, "
            f"{result.steps} steps")
    except Exception as exc:  # noqa: BLE001
        res["light_material"] = {"error": f"{type(exc).__name__}: {exc}"[:2000],
                                 "traceback": traceback.format_exc()[-3000:]}
        log(f"  light+material fit failed: {exc!r}"[:300])
    return res


def _fit_direct(log, size: int, steps: int) -> dict:
    """Fallback without the fitting package: optimistix LM directly over `dr.render`
    (pose `model = M0 · T(δ_t) · R(δ_r)`)."""
    import optimistix as optx

    res = {}
    mesh = dr.default_object(dtype=F32)
    faces_arr = mesh.faces
    cam = dr.Camera.look_at(f32(EYE), f32(TARGET), f32(UP), fov_y=FOV_Y, near=NEAR, far=FAR,
                            width=size, height=size)
    lr = lights_rest_default()

    def scene_of(model, light_pos, material):
        lights = (dr.AmbientLight(lr["ambient_color"], lr["ambient_intensity"]),
                  dr.PointLight(light_pos, lr["point_color"], lr["point_intensity"]))
        return dr.Scene(dr.Mesh(vertices=mesh.vertices, faces=faces_arr, normals=mesh.normals),
                        cam, lights, material, model)

    M0 = jnp.eye(4, dtype=F32)

    def pose_model(delta):
        return M0 @ tf.translate(delta[3:]) @ tf.rotation_from_rotvec(delta[:3])

    # --- pose fit (soft, silhouettes + shading) -------------------------------------------
    try:
        true = f32(POSE_DELTA_TRUE)
        mat = material_default()
        lp0 = f32(LIGHT_POSITION)
        probe = make_settings("soft", 1e-4, None)
        t_plan = time.perf_counter()
        cap = max(dr.plan_capacity(scene_of(pose_model(d), lp0, mat), probe)
                  for d in (true, jnp.zeros(6, F32), 2 * true))
        settings = make_settings("soft", 1e-4, cap)
        target = dr.render(scene_of(pose_model(true), lp0, mat), settings)
        t_img = jnp.concatenate([target.rgb, target.alpha[..., None]], -1)
        plan_s = time.perf_counter() - t_plan

        def residuals(delta, args):
            out = dr.render(scene_of(pose_model(delta), lp0, mat), settings)
            return (jnp.concatenate([out.rgb, out.alpha[..., None]], -1) - t_img).reshape(-1)

        solver = optx.LevenbergMarquardt(rtol=1e-4, atol=1e-4)

        @jax.jit
        def solve(y0):
            sol = optx.least_squares(residuals, solver, y0, max_steps=steps,
                                     throw=False)
            return sol.value, sol.stats["num_steps"], sol.result

        y0 = jnp.zeros(6, F32)
        t0 = time.perf_counter()
        value, steps, result = jax.block_until_ready(solve(y0))
        wall = time.perf_counter() - t0
        t0 = time.perf_counter()
        jax.block_until_ready(solve(y0 + 1e-4))
        warm = time.perf_counter() - t0
        v = np.asarray(value)
        rot_err = float(np.linalg.norm(v[:3] - np.asarray(true[:3])))
        tr_err = float(np.linalg.norm(v[3:] - np.asarray(true[3:])))
        res["pose"] = {
            "what": "6-DoF pose δ (rotvec + translation; model = M0·T(δ_t)·R(δ_r)), "
                    f"default_object ({faces_arr.shape[0]} faces), {size}², soft σ=γ=1e-4, "
                    "rgb+alpha residuals, optimistix LevenbergMarquardt(rtol=atol=1e-4, "
                    f"forward-mode Jacobian), max {steps} steps, from δ=0 to "
                    f"δ*={POSE_DELTA_TRUE}",
            "wall_s_including_compile": wall, "warm_wall_s": warm, "steps": int(steps),
            "warm_s_per_step": warm / max(int(steps), 1), "planning_s": plan_s,
            "result": str(result), "capacity": cap,
            "converged": bool(rot_err < 1e-2 and tr_err < 1e-2),
            "final_rotation_error_rad": rot_err, "final_translation_error": tr_err,
            "initial_rotation_error_rad": float(np.linalg.norm(np.asarray(true[:3]))),
        }
        log(f"  pose fit: {wall:.2f} s incl. compile, {warm:.2f} s warm, {int(steps)} steps, "
            f"errors {rot_err:.2g} rad / {tr_err:.2g}")
    except Exception as exc:  # noqa: BLE001
        res["pose"] = {"error": f"{type(exc).__name__}: {exc}"[:2000]}
        log(f"  pose fit failed: {exc!r}"[:300])

    # --- light + material fit (hard; shading gradients only) ------------------------------
    try:
        settings = make_settings("hard", None, None)
        settings = make_settings("hard", None, dr.plan_capacity(
            scene_of(M0, f32(LIGHT_POSITION), material_default()), settings))
        true = dict(light=f32((1.5, 2.5, 2.0)), kd=f32(0.6), ks=f32(0.3),
                    color=f32((0.3, 0.6, 0.8)))
        init = dict(light=f32(LIGHT_POSITION), kd=f32(0.7), ks=f32(0.4),
                    color=f32(MATERIAL["color"]))

        def mat_of(p):
            return dr.Material(color=p["color"], ka=f32(MATERIAL["ka"]), kd=p["kd"], ks=p["ks"],
                               shininess=f32(MATERIAL["shininess"]),
                               specular=MATERIAL["specular"])

        target = dr.render(scene_of(M0, true["light"], mat_of(true)), settings).rgb

        def residuals(p, args):
            return (dr.render(scene_of(M0, p["light"], mat_of(p)), settings).rgb
                    - target).reshape(-1)

        solver = optx.LevenbergMarquardt(rtol=1e-6, atol=1e-6)

        @jax.jit
        def solve(y0):
            sol = optx.least_squares(residuals, solver, y0, max_steps=steps,
                                     throw=False)
            return sol.value, sol.stats["num_steps"], sol.result

        t0 = time.perf_counter()
        value, steps, result = jax.block_until_ready(solve(init))
        wall = time.perf_counter() - t0
        t0 = time.perf_counter()
        jax.block_until_ready(solve(jax.tree.map(lambda x: x * 1.01, init)))
        warm = time.perf_counter() - t0
        errs = {k: float(np.max(np.abs(np.asarray(value[k]) - np.asarray(true[k]))))
                for k in true}
        res["light_material"] = {
            "what": f"point light position + kd, ks, colour (8 parameters), {size}², hard, rgb "
                    "residuals, optimistix LevenbergMarquardt(rtol=atol=1e-6), max "
                    f"{steps} steps",
            "wall_s_including_compile": wall, "warm_wall_s": warm, "steps": int(steps),
            "result": str(result), "final_abs_errors": errs,
            "converged": bool(max(errs.values()) < 1e-3)}
        log(f"  light+material fit: {wall:.2f} s incl. compile, {warm:.2f} s warm, "
            f"{int(steps)} steps")
    except Exception as exc:  # noqa: BLE001
        res["light_material"] = {"error": f"{type(exc).__name__}: {exc}"[:2000]}
        log(f"  light+material fit failed: {exc!r}"[:300])
    return res


def profile_stages(faces: int, size: int, mode: str, sigma: float | None, repeats: int) -> dict:
    """Time the render stages separately (each jitted on its own, inputs precomputed).

    Mirrors `diffrast.render._render`: setup (transforms, clip, window triangles) + slots
    (pixel boxes, fragment slots) | surface (world geometry, normals) | visibility (z-buffer
    or soft candidates, no gradient) | shading + blend. Backward: the differentiable chain
    (setup + surface + blend, visibility held fixed) under `jax.grad`, and the full fwd+bwd.
    """
    import math as _m

    from diffrast.blend import hard_blend, soft_blend
    from diffrast.raster import expand_fragments, pixel_bounds
    from diffrast.surface import fragment_depth, prepare_surface
    from diffrast.visibility import soft_candidates, zbuffer

    rm = _render_module()
    params, faces_arr = make_params(faces)
    lr = lights_rest_default()
    eye = f32(EYE)
    cap, needed = plan(params, faces_arr, np.asarray([EYE]), size, mode, sigma, lr)
    settings = make_settings(mode, sigma, cap)
    chunk = min(settings.chunk, cap)
    capacity = chunk * _m.ceil(cap / chunk)
    W = H = size

    def setup(params):
        scene = build_scene(params, faces_arr, eye, lr, size)
        return rm._triangles(scene, settings), rm._radius_px(settings, W, H)

    def slots_of(tris, radius):
        return expand_fragments(pixel_bounds(tris, W, H, radius), W, H, capacity)

    def surface_of(params):
        scene = build_scene(params, faces_arr, eye, lr, size)
        return prepare_surface(scene.mesh, scene.model, scene.camera, scene.material,
                               scene.lights, "phong", two_sided=False,
                               tris=rm._triangles(scene, settings), stacked=mode == "soft")

    cam = build_scene(params, faces_arr, eye, lr, size).camera

    def lights_of(params):
        return build_scene(params, faces_arr, eye, lr, size).lights

    def visibility(tris, slots, surface, radius):
        if mode == "hard":
            return zbuffer(tris, slots, W, H, chunk)

        def depth_of(frags):
            return (cam.far - fragment_depth(surface, frags)) / (cam.far - cam.near)
        return soft_candidates(tris, slots, W, H, chunk, radius, depth_of,
                               settings.background_depth)

    bg = settings.background

    def blend(tris, slots, vis, surface, params, radius):
        if mode == "hard":
            return hard_blend(tris, vis, surface, params["material"], lights_of(params), W, H,
                              bg)[:2]
        cand, inside, zmax = vis
        return soft_blend(tris, slots, cand, inside, zmax, surface, params["material"],
                          lights_of(params), width=W, height=H, chunk=chunk,
                          sigma=settings.sigma, gamma=settings.gamma, eps=settings.eps,
                          near=cam.near, far=cam.far, background=bg,
                          background_depth=settings.background_depth)[:2]

    def timed(fn, *args):
        compiled, ct = compile_fn(fn, args)
        tm, out = time_compiled(compiled, args, repeats)
        return {"min_s": tm["min_s"], "median_s": tm["median_s"], "compile_s": ct["compile_s"]}, out

    stages = {}
    stages["setup (transforms, clip, window triangles)"], (tris, radius) = timed(setup, params)
    stages["slots (pixel boxes, fragment slots)"], slots = timed(slots_of, tris, radius)
    stages["surface (world geometry, normals)"], surface = timed(surface_of, params)
    stages["visibility (no gradient)"], vis = timed(visibility, tris, slots, surface, radius)
    stages["shading + blend"], _ = timed(blend, tris, slots, vis, surface, params, radius)
    t_rgb = jnp.full((size, size, 3), 0.5, F32)

    def chain_loss(params):
        tris, radius = setup(params)
        surface = surface_of(params)
        rgb, alpha = blend(tris, slots, vis, surface, params, radius)
        return jnp.mean((rgb - t_rgb.reshape(-1, 3)) ** 2) + jnp.mean((alpha - 0.5) ** 2)

    back = {}
    back["differentiable chain fwd+bwd (setup + surface + shading/blend; visibility fixed)"], _ = \
        timed(jax.value_and_grad(chain_loss), params)
    images, fwd_bwd = make_functions(size, 1)
    eyes = f32(batch_eyes(1))
    full_args = (params, eyes, faces_arr, lr, settings, t_rgb[None],
                 jnp.full((1, size, size), 0.5, F32))
    back["full fwd+bwd (render)"], _ = timed(fwd_bwd, *full_args)
    back["full fwd (render)"], _ = timed(images, *full_args[:5])
    ops = {"fwd": xla_op_profile(images, full_args[:5]),
           "fwd_bwd": xla_op_profile(fwd_bwd, full_args)}
    total_fwd = sum(s["min_s"] for s in stages.values())
    for s in stages.values():
        s["share_of_stage_sum"] = s["min_s"] / total_fwd
    dominant = max(stages, key=lambda k: stages[k]["min_s"])
    return {"mode": mode, "sigma": sigma, "faces": faces, "size": size, "capacity": capacity,
            "fragments_needed": needed, "chunk": chunk, "stages_fwd": stages,
            "backward": back, "stage_sum_fwd_s": total_fwd, "dominant_fwd_stage": dominant,
            "xla_ops": ops}


def xla_op_profile(fn, args, top: int = 12, calls: int = 3) -> dict:
    """Per-XLA-op time of one jitted function from a `jax.profiler` trace (host CPU events).

    Returns `{"total_ms", "top": [(op name, ms per call, count per call), ...]}`; this is what
    found the slow spots in this code base (fusions XLA:CPU emits badly), where stage timings
    mislead because fusion crosses stage boundaries.
    """
    import collections
    import glob
    import gzip
    import json
    import shutil
    import tempfile

    f = jax.jit(fn)
    jax.block_until_ready(f(*args))
    tmp = tempfile.mkdtemp(prefix="diffrast-trace-")
    try:
        with jax.profiler.trace(tmp, create_perfetto_trace=True):
            for _ in range(calls):
                jax.block_until_ready(f(*args))
        files = glob.glob(os.path.join(tmp, "**", "*.trace.json.gz"), recursive=True)
        if not files:
            return {"total_ms": None, "top": [], "note": "no trace written"}
        with gzip.open(files[0]) as fh:
            data = json.load(fh)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    events = data["traceEvents"] if isinstance(data, dict) else data
    dur, cnt = collections.Counter(), collections.Counter()
    skip = ("$", "Pjit", "Common", "ThunkExecutor", "while", "cond")  # containers, not ops
    for e in events:
        if e.get("ph") == "X" and not str(e.get("name", "")).startswith(skip):
            dur[e["name"]] += e.get("dur", 0)
            cnt[e["name"]] += 1
    return {"total_ms": sum(dur.values()) / calls / 1e3,
            "top": [(k, v / calls / 1e3, cnt[k] // calls) for k, v in dur.most_common(top)]}


# ---------------------------------------------------------------------------------------------
# Machine / versions
# ---------------------------------------------------------------------------------------------


def git_commit() -> str | None:
    """The checkout's commit (`+dirty` with uncommitted changes), or None outside git."""
    import subprocess
    root = pathlib.Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, text=True,
                              capture_output=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=root, text=True, capture_output=True, timeout=10,
                               check=False).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ("+dirty" if dirty.strip() else "")


def machine_info() -> dict:
    cpu = "?"
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.lower().startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    mem = None
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemTotal"):
                    mem = int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        aff = len(os.sched_getaffinity(0))
    except AttributeError:
        aff = None
    return {"cpu_model": cpu, "cores": os.cpu_count(), "cores_usable": aff,
            "memory_total_bytes": mem, "platform": platform.platform(),
            "loadavg_start": list(os.getloadavg()),
            "jax_devices": [str(d) for d in jax.devices()],
            "XLA_FLAGS": os.environ.get("XLA_FLAGS", "")}


def versions(gl) -> dict:
    def v(name):
        try:
            return importlib.import_module(name).__version__
        except Exception:  # noqa: BLE001
            return None

    import jaxlib
    d = {"python": platform.python_version(), "jax": jax.__version__,
         "jaxlib": jaxlib.__version__, "numpy": np.__version__, "equinox": v("equinox"),
         "optimistix": v("optimistix"), "moderngl": v("moderngl"), "diffrast": dr.__version__,
         "x64": bool(jax.config.jax_enable_x64)}
    if gl.info:
        d["gl_renderer"] = gl.info["GL_RENDERER"]
        d["gl_version"] = gl.info["GL_VERSION"]
        d["LP_NUM_THREADS"] = gl.info["LP_NUM_THREADS"]
    else:
        d["gl_renderer"] = None
    return d


# ---------------------------------------------------------------------------------------------
# Markdown report
# ---------------------------------------------------------------------------------------------


def _fmt(x, nd=1, scale=1.0):
    return "–" if x is None else f"{x * scale:.{nd}f}"


def write_markdown(results: dict, path: str | os.PathLike) -> None:
    m, v, cfg = results["machine"], results["versions"], results["config"]
    L = ["# diffrast benchmark results", "",
         f"Generated by `{results.get('command', 'python -m benchmarks.run')}` on "
         f"{results['date']}. Protocol and column meanings: `benchmarks/README.md`.", "",
         "## Machine and versions", "",
         f"* CPU: {m['cpu_model']}, {m['cores']} cores ({m.get('cores_usable')} usable), "
         f"{_fmt((m.get('memory_total_bytes') or 0) / 2**30, 1)} GiB RAM; load average "
         f"{m['loadavg_start']} at start, {m.get('loadavg_end')} at end",
         f"* Python {v['python']}, jax {v['jax']}, jaxlib {v['jaxlib']}, numpy {v['numpy']}, "
         f"equinox {v['equinox']}, optimistix {v['optimistix']}, moderngl {v['moderngl']}, "
         f"diffrast {v['diffrast']}",
         f"* OpenGL reference: {v.get('gl_renderer') or 'unavailable'} "
         f"({v.get('gl_version') or '-'}, LP_NUM_THREADS {v.get('LP_NUM_THREADS', '-')})",
         f"* Config: sizes {cfg['sizes']}, faces {cfg['faces']}, modes {cfg['modes']}, "
         f"σ {cfg['sigmas']}, batch {cfg['batch']} ({cfg.get('batch_method', 'vmap')}), "
         f"repeats {cfg['repeats']}, max slots {cfg['max_slots']:,}", ""]
    L += ["## Targets (standard scene: "
          f"{cfg['std_faces']:,} faces, {cfg['std_size']}², point light (2, 2, 2), Phong)", "",
          "| target | value | limit | result |", "|---|---|---|---|"]
    for t in results.get("targets", []):
        res = {True: "**pass**", False: "**FAIL**", None: "not measured"}[t["passed"]]
        val = "–" if t["value"] is None else f"{t['value']:.3g} {t['unit']}"
        lim = "–" if t["target"] is None else f"{t['target']:g} {t['unit']}"
        L.append(f"| {t['description']} | {val} | {lim} | {res} |")
    L += ["", f"PyTorch3D anchor: {PYTORCH3D_CPU_SOURCE}.", ""]
    analysis = pathlib.Path(__file__).with_name("analysis.md")
    if analysis.exists():  # hand-written: what dominates each missed target, what would close it
        L += [analysis.read_text().rstrip(), ""]
    L += ["## All cases", "",
          "Times are min / median over the timed runs, in ms; compile in s; memory in MB "
          "(10^6 bytes); `gl` = Mesa llvmpipe forward (same scene, same run); ratios use the "
          "minima.", "",
          "| mode | faces | size | batch | frags needed | fwd | fwd+bwd | compile fwd / f+b | "
          "mem f+b (compiled) | RSS f+b | llvmpipe fwd | fwd/gl | f+b/gl |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    skipped = []
    for c in results["cases"]:
        if c["kind"] != "grid":
            continue
        lab = mode_label(c["mode"], c["sigma"])
        if c["status"] != "ok":
            skipped.append(c)
            continue
        f, b, g = c.get("fwd", {}), c.get("fwd_bwd", {}), c.get("llvmpipe") or {}
        r = c.get("ratio_vs_llvmpipe", {})
        L.append(
            f"| {lab} | {c['faces']:,} | {c['size']} | {_batch_label(c)} | "
            f"{c['fragments_needed']:,.0f} | {_fmt(f.get('min_s'), 1, 1e3)} / "
            f"{_fmt(f.get('median_s'), 1, 1e3)} | {_fmt(b.get('min_s'), 1, 1e3)} / "
            f"{_fmt(b.get('median_s'), 1, 1e3)} | {_fmt(f.get('compile_s'))} / "
            f"{_fmt(b.get('compile_s'))} | "
            f"{_fmt((b.get('memory') or {}).get('total_bytes'), 0, 1e-6)} | "
            f"{_fmt(b.get('rss_peak_delta_bytes'), 0, 1e-6)} | {_fmt(g.get('min_s'), 2, 1e3)} | "
            f"{_fmt(r.get('fwd'), 2)} | {_fmt(r.get('fwd_bwd'), 2)} |")
    if skipped:
        L += ["", "Skipped or failed:", ""]
        L += [f"* {c['id']}: {c['status']} — {c.get('reason', '')}" for c in skipped]
    sc = results.get("scaling", {})
    if sc.get("faces"):
        L += ["", f"## Scaling with faces ({cfg['std_size']}², fixed screen coverage)", "",
              "| series | faces → min time (ms) | log-log slope |", "|---|---|---|"]
        for lab, d in sorted(sc["faces"].items()):
            pts = ", ".join(f"{fc:,}: {t * 1e3:.1f}" for fc, t in d["points"])
            L.append(f"| {lab} | {pts} | {_fmt(d['slope'], 2)} |")
    if sc.get("coverage"):
        L += ["", f"## Scaling with covered pixels ({cfg['std_faces']:,} faces, "
              f"{cfg['std_size']}², sphere radius sweep, fwd+bwd)", "",
              "| series | radius: covered px → min time (ms) | log-log slope |", "|---|---|---|"]
        for lab, d in sorted(sc["coverage"].items()):
            pts = ", ".join(f"{r:g}: {px:,} → {t * 1e3:.1f}" for r, px, t in d["points"])
            L.append(f"| {lab} | {pts} | {_fmt(d['slope'], 2)} |")
    rc = results.get("recompile")
    if rc:
        L += ["", "## Recompilation", ""]
        if "traces" in rc:
            L.append(f"One jitted soft fwd+bwd ({rc['faces']:,} faces, {rc['size']}²) called "
                     f"with: {', '.join(rc['changes'])}: **{rc['traces']} trace(s)**, "
                     f"{rc['backend_compiles_after_first_call']} XLA compiles after the first "
                     f"call.")
            ev = rc.get("eager_render_sigma_sweep")
            if isinstance(ev, list):
                L.append("")
                L.append("Eager `dr.render` (capacity planned per call) over σ: " + "; ".join(
                    f"σ={e['sigma']:g}: capacity {e['planned_capacity']:,}, "
                    f"{e['backend_compiles']} compiles" for e in ev) + ".")
        else:
            L.append(f"error: {rc.get('error')}")
    fit = results.get("fit")
    if fit:
        L += ["", "## Fitting (the main job)", ""]
        for k in ("pose", "light_material"):
            d = fit.get(k, {})
            if "error" in d:
                L.append(f"* {k}: error — {d['error']}")
            elif d:
                extra = (f"rotation error {d['final_rotation_error_rad']:.2g} rad, translation "
                         f"error {d['final_translation_error']:.2g}" if k == "pose" else
                         ("max abs errors " if "final_abs_errors" in d else
                          "relative errors ") + ", ".join(
                             f"{n} {e:.2g}" for n, e in (d.get("final_abs_errors")
                                                         or d.get("final_rel_errors")).items()))
                L.append(f"* {k}: {d['what']}: **{d['wall_s_including_compile']:.2f} s** "
                         f"including compilation, {d['warm_wall_s']:.2f} s warm, "
                         f"{d['steps']} steps, converged: {d.get('converged')} "
                         f"({d['result']}); {extra}")
        fp = fit.get("fitting_package", {})
        L.append(f"* fitting package: importable {fp.get('importable')}, used "
                 f"{fp.get('used')}" + (f", missing API {fp['missing']}" if fp.get("missing")
                                         else "") + (f" ({fp['note']})" if fp.get("note")
                                                     else ""))
    prof = results.get("profile")
    L += ["", "## What dominates", ""]
    if prof:
        for p in prof if isinstance(prof, list) else [prof]:
            if "error" in p:
                L.append(f"profile error: {p['error']}")
                continue
            lab = mode_label(p["mode"], p["sigma"])
            L += [f"Standard {lab} case ({p['faces']:,} faces, {p['size']}², "
                  f"{p['fragments_needed']:,.0f} fragments needed, capacity "
                  f"{p['capacity']:,}, chunk {p['chunk']:,}); each stage jitted on its own:", "",
                  "| stage | min ms | median ms | share of stage sum |", "|---|---|---|---|"]
            for name, s in p["stages_fwd"].items():
                L.append(f"| {name} | {s['min_s'] * 1e3:.1f} | {s['median_s'] * 1e3:.1f} | "
                         f"{100 * s['share_of_stage_sum']:.0f}% |")
            for name, s in p["backward"].items():
                L.append(f"| {name} | {s['min_s'] * 1e3:.1f} | {s['median_s'] * 1e3:.1f} | |")
            L += ["", f"Forward is dominated by **{p['dominant_fwd_stage']}** "
                  f"({100 * p['stages_fwd'][p['dominant_fwd_stage']]['share_of_stage_sum']:.0f}%"
                  " of the stage sum).", ""]
            for which, op in (p.get("xla_ops") or {}).items():
                if not op.get("top"):
                    continue
                L += [f"Top XLA ops, full {which} (jax.profiler, per call):", "",
                      "| XLA op | ms per call | count per call |", "|---|---|---|"]
                L += [f"| `{name}` | {ms:.2f} | {n} |" for name, ms, n in op["top"]
                      if not name.startswith(("cond", "while"))]  # containers
                L.append("")
    else:
        L.append("Not profiled (run with `--profile`).")
    pathlib.Path(path).write_text("\n".join(L) + "\n")


# ---------------------------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------------------------


def _ints(s):
    return [int(x) for x in s.split(",") if x.strip()]


def _floats(s):
    return [float(x) for x in s.split(",") if x.strip()]


def _slots(s):
    s = s.strip().upper()
    mult = {"K": 1 << 10, "M": 1 << 20, "G": 1 << 30}.get(s[-1:], 1)
    return int(float(s[:-1] if s[-1:] in "KMG" else s) * mult)


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.run", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true",
                   help="small grid (64,128 px; 1,280 and 5,120 faces; σ 1e-4; batch 1; 3 "
                        "repeats); implies --no-targets unless --targets is given")
    p.add_argument("--out", default="benchmarks/results.json", help="JSON output path")
    p.add_argument("--sizes", type=_ints, help="image sizes (square), e.g. 64,128,256,512")
    p.add_argument("--faces", type=_ints, help="ico-sphere face counts (20·4^n)")
    p.add_argument("--modes", type=lambda s: [x.strip() for x in s.split(",")],
                   help="hard,soft")
    p.add_argument("--sigmas", type=_floats, help="soft σ = γ values (default 1e-4,1e-5)")
    p.add_argument("--batch", type=_ints, help="batch sizes (camera eyes), e.g. 1,8")
    p.add_argument("--batch-method", choices=BATCH_METHODS, default="map",
                   help="how a batch is rendered: jax.lax.map (default) or jax.vmap")
    p.add_argument("--repeats", type=int, help="timed runs per measurement (≥ 3 for the "
                   "protocol; default 5, or 3 with --quick)")
    p.add_argument("--max-slots", type=_slots, default=_slots("64M"),
                   help="skip cases whose planned fragment slots × batch exceed this (64M)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--llvmpipe", dest="llvmpipe", action="store_true", default=None,
                   help="time Mesa llvmpipe side by side (default: on when EGL works)")
    g.add_argument("--no-llvmpipe", dest="llvmpipe", action="store_false")
    g2 = p.add_mutually_exclusive_group()
    g2.add_argument("--targets", dest="targets", action="store_true", default=None,
                    help="also run the target experiments on the standard scene: standard "
                         "cases, face sweep at the standard size, radius sweep, recompile "
                         "count (default: on, off with --quick)")
    g2.add_argument("--no-targets", dest="targets", action="store_false")
    p.add_argument("--std-faces", type=int, default=20480, help=argparse.SUPPRESS)
    p.add_argument("--std-size", type=int, default=256, help=argparse.SUPPRESS)
    p.add_argument("--radii", type=_floats, default=list(COVERAGE_RADII),
                   help="sphere radii of the covered-pixels sweep (default 0.25,0.5,0.75,1)")
    p.add_argument("--fit", action="store_true", help="time the pose and light+material fits")
    p.add_argument("--profile", action="store_true",
                   help="time the render stages of the standard soft (and hard) case")
    p.add_argument("--resume", action="store_true",
                   help="reuse the finished cases of an existing --out JSON (same machine!)")
    p.add_argument("--write-results", metavar="MD", help="also write a markdown report")
    p.add_argument("--from-json", metavar="JSON",
                   help="no measurements: render --write-results from an earlier JSON")
    a = p.parse_args(argv)
    base = QUICK if a.quick else FULL
    for k in ("sizes", "faces", "modes", "sigmas", "batch", "repeats"):
        if getattr(a, k) is None:
            setattr(a, k, base[k])
    if a.targets is None:
        a.targets = not a.quick
    for m in a.modes:
        if m not in ("hard", "soft"):
            p.error(f"--modes: unknown mode {m!r} (hard, soft)")
    for f in a.faces + [a.std_faces]:
        if f not in FACES_TO_LEVEL:
            p.error(f"--faces: {f} is not an ico-sphere face count 20·4^n (1280, 5120, 20480, "
                    "81920, 327680)")
    if a.repeats < 1:
        p.error("--repeats must be ≥ 1")
    if a.llvmpipe is None:
        a.llvmpipe = True  # on by default; silently off (with the reason) when EGL fails
        a.llvmpipe_explicit = False
    else:
        a.llvmpipe_explicit = a.llvmpipe
    return a


def main(argv=None, log=print) -> dict:
    a = parse_args(argv)
    if a.from_json:
        results = json.loads(pathlib.Path(a.from_json).read_text())
        if not a.write_results:
            raise SystemExit("--from-json needs --write-results")
        write_markdown(results, a.write_results)
        log(f"wrote {a.write_results}")
        return results
    runner = Runner(a, log)
    if a.llvmpipe_explicit and not runner.gl.enabled:
        log(f"warning: --llvmpipe asked for but unavailable: {runner.gl.reason}")
    results = {
        "schema": SCHEMA,
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "command": "python -m benchmarks.run " + " ".join(sys.argv[1:] if argv is None
                                                          else argv),
        "machine": machine_info(), "versions": versions(runner.gl),
        "config": {k: getattr(a, k) for k in ("sizes", "faces", "modes", "sigmas", "batch",
                                              "batch_method", "repeats", "max_slots",
                                              "llvmpipe", "quick", "targets", "fit",
                                              "profile", "std_faces", "std_size", "radii")},
        "scene": {"mesh": "dr.icosphere(n), radius 1 at the origin (n = log4(faces/20))",
                  "camera": {"eye": EYE, "target": TARGET, "up": UP, "fov_y_deg": FOV_Y,
                             "near": NEAR, "far": FAR},
                  "batch_eyes": f"EYE + {BATCH_EYE_OFFSET}·(cos 2πk/B, sin 2πk/B, 0)",
                  "lights": {"ambient_intensity": AMBIENT_INTENSITY,
                             "point_position": LIGHT_POSITION},
                  "material": MATERIAL, "shading": "phong", "cull_backfaces": True,
                  "soft": {"eps": EPS, "background_depth": BACKGROUND_DEPTH, "gamma": "= σ"},
                  "loss": "mean((rgb − 0.5)²) + mean((alpha − 0.5)²) over the batch",
                  "grad_wrt": ["vertices", "rotvec", "translation", "light_position",
                               "material (color, ka, kd, ks, shininess)"]},
        "llvmpipe": {"enabled": runner.gl.enabled, "reason": runner.gl.reason,
                     "info": runner.gl.info},
        "cases": [],
    }
    out_path = pathlib.Path(a.out)
    if a.resume and out_path.exists():
        for c in json.loads(out_path.read_text()).get("cases", []):
            if c.get("status") in ("ok", "skipped"):
                method = c["batch_method"] = batch_method_of(c)
                runner.cases[case_key(c["mode"], c["sigma"], c["faces"], c["size"], c["batch"],
                                      c["radius"], method)] = c
        log(f"resuming: {len(runner.cases)} finished cases from {out_path}")

    def save():
        results["cases"] = list(runner.cases.values())
        results["machine"]["loadavg_end"] = list(os.getloadavg())
        out_path.parent.mkdir(parents=True, exist_ok=True)
        tmp = out_path.with_suffix(out_path.suffix + ".tmp")
        tmp.write_text(json.dumps(results, indent=1, default=str))
        tmp.replace(out_path)

    log(f"diffrast benchmarks — {results['machine']['cpu_model']}, "
        f"{results['machine']['cores']} cores, jax {jax.__version__}; llvmpipe "
        f"{'on: ' + runner.gl.info['GL_RENDERER'] if runner.gl.enabled else 'off'}")
    log(header())
    try:
        for batch in a.batch:
            for mode in a.modes:
                for sigma in (a.sigmas if mode == "soft" else [None]):
                    for faces in a.faces:
                        for size in a.sizes:
                            runner.case(mode, sigma, faces, size, batch)
                            save()
        if a.targets:
            log("targets: standard cases, face sweep, radius sweep")
            F, S = a.std_faces, a.std_size
            for mode, sigma in (("hard", None), ("soft", 1e-4)):
                runner.case(mode, sigma, F, S, 1)
                for faces in a.faces:
                    runner.case(mode, sigma, faces, S, 1, what=("fwd_bwd",))
                for r in a.radii:
                    runner.case(mode, sigma, F, S, 1, radius=r, kind="coverage",
                                what=("fwd", "fwd_bwd"))
                save()
            log("targets: recompile check")
            try:
                results["recompile"] = recompile_check(S, F)
            except Exception as exc:  # noqa: BLE001
                results["recompile"] = {"error": f"{type(exc).__name__}: {exc}"[:2000]}
            save()
        if a.fit:
            log("fit benchmarks")
            results["fit"] = fit_benchmarks(log)
            save()
        if a.profile:
            log("profile: stages of the standard cases")
            results["profile"] = []
            for mode, sigma in (("soft", 1e-4), ("hard", None)):
                try:
                    results["profile"].append(profile_stages(a.std_faces, a.std_size, mode,
                                                             sigma, a.repeats))
                except Exception as exc:  # noqa: BLE001
                    results["profile"].append({"mode": mode, "sigma": sigma,
                                               "error": f"{type(exc).__name__}: {exc}"[:2000]})
                save()
        results["targets"] = evaluate_targets(runner, results)
        save()
    finally:
        runner.gl.release()
    log("")
    log("targets:")
    for t in results["targets"]:
        res = {True: "PASS", False: "FAIL", None: "n/a "}[t["passed"]]
        val = "-" if t["value"] is None else f"{t['value']:.3g}{t['unit']}"
        log(f"  [{res}] {t['description']}: {val}"
            + (f" ({t['detail']})" if isinstance(t["detail"], str) else ""))
    log(f"wrote {out_path}")
    if a.write_results:
        write_markdown(results, a.write_results)
        log(f"wrote {a.write_results}")
    return results


if __name__ == "__main__":
    main()
