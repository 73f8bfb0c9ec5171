"""Cases: what one measurement is, how it is named, keyed, measured and printed, and the sweeps.

A case is one (mode, σ, faces, size, batch, radius) configuration; `Runner.case` plans its
capacity, skips it when capacity × batch exceeds `--max-slots`, else compiles and times the
forward and forward+backward passes (and llvmpipe, side by side), and caches the result dict
(the JSON's `cases` entries) by `case_key`.
"""

from __future__ import annotations

import datetime
import json
import traceback

import jax.numpy as jnp
import numpy as np

from .gl_side import LlvmpipeCache, agreement
from .harness import compile_fn, memory_of, time_compiled
from .machine import git_commit
from .scenes import (
    F32,
    FACES_TO_LEVEL,
    batch_eyes,
    f32,
    lights_rest_default,
    make_functions,
    make_params,
    make_settings,
    plan,
)

# ---------------------------------------------------------------------------------------------
# Names and keys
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


def batch_method_of(c) -> str | None:
    """A case's batch method; batches measured before it was recorded used vmap."""
    return c.get("batch_method") or (None if c["batch"] == 1 else "vmap")


def batch_label(c) -> str:
    return str(c["batch"]) if c["batch"] == 1 else f"{c['batch']} ({batch_method_of(c)})"


# ---------------------------------------------------------------------------------------------
# The printed table (one row per finished case)
# ---------------------------------------------------------------------------------------------


def _ms(d, k="min_s"):
    return f"{1e3 * d[k]:.1f}" if d and k in d else "-"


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
# Measuring
# ---------------------------------------------------------------------------------------------


class Runner:
    def __init__(self, args, log=print):
        self.args = args
        self.log = log
        self.cases = {}
        self.gl = LlvmpipeCache(args.llvmpipe, args.repeats)

    def resume(self, path) -> None:
        """Keep the finished (ok or skipped) cases of an earlier results JSON at `path`."""
        for c in json.loads(path.read_text()).get("cases", []):
            if c.get("status") in ("ok", "skipped"):
                method = c["batch_method"] = batch_method_of(c)
                self.cases[case_key(c["mode"], c["sigma"], c["faces"], c["size"], c["batch"],
                                    c["radius"], method)] = c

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
# Sweeps
# ---------------------------------------------------------------------------------------------


def run_grid(runner: Runner, save) -> None:
    """Every (batch, mode, σ, faces, size) of the configuration; `save()` after each case."""
    a = runner.args
    for batch in a.batch:
        for mode in a.modes:
            for sigma in (a.sigmas if mode == "soft" else [None]):
                for faces in a.faces:
                    for size in a.sizes:
                        runner.case(mode, sigma, faces, size, batch)
                        save()


def run_target_cases(runner: Runner, save) -> None:
    """The cases the targets need, hard and soft (σ 1e-4): the standard case, the face sweep
    at the standard size and the radius (covered pixels) sweep at the standard faces."""
    a = runner.args
    F, S = a.std_faces, a.std_size
    for mode, sigma in (("hard", None), ("soft", 1e-4)):
        runner.case(mode, sigma, F, S, 1)
        for faces in a.faces:
            runner.case(mode, sigma, faces, S, 1, what=("fwd_bwd",))
        for r in a.radii:
            runner.case(mode, sigma, F, S, 1, radius=r, kind="coverage",
                        what=("fwd", "fwd_bwd"))
        save()
