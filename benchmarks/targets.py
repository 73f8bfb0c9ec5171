"""The issue's targets, checked against the measured cases (benchmarks/README.md, "Targets").

`evaluate_targets` returns one record per target (`name`, `description`, `value`, `target`,
`unit`, `passed`, `detail`); `passed` is None when the target was not measured in this run.
It also stores the scaling series (time vs faces, time vs covered pixels) under
`results["scaling"]`.
"""

from __future__ import annotations

from .cases import case_key, mode_label
from .harness import loglog_slope

# The PyTorch3D CPU anchor for the standard soft scene (20,480 faces, 256², fwd+bwd):
# 71 s — a constant quoted in the issue, not measured here.
PYTORCH3D_CPU_FWD_BWD_S = 71.0
PYTORCH3D_CPU_SOURCE = ("the issue's PyTorch3D CPU figure: 71 s forward+backward for the "
                        "standard soft scene (quoted constant, not measured here)")

TARGETS = dict(
    hard_vs_llvmpipe=2.0,         # hard fwd+bwd ≤ 2 × llvmpipe forward (same run; issue 12)
    soft_fwd_bwd_s=0.150,         # soft (σ = γ = 1e-4) fwd+bwd ≤ 150 ms
    soft_bwd_ratio=2.0,           # … and ≤ 2 × its own forward (issue 12)
    soft_1e5_fwd_bwd_s=0.060,     # soft σ = γ = 1e-5 fwd+bwd ≤ 60 ms (issue 12)
    lm_step_compile_s=5.0,        # the pose fit's LM step compiles in ≤ 5 s (issue 12)
    pose_fit_warm_s=3.0,          # pose fit with a warm persistent cache ≤ 3 s (issue 12)
    pose_fit_cold_s=10.0,         # … with an empty cache ≤ 10 s
    demo_warm_s=10.0,             # `diffrast demo` with a warm cache ≤ 10 s
    soft_speedup_vs_pytorch3d=100.0,
    soft_peak_memory_bytes=500e6,  # ≤ 500 MB (10^6 bytes)
    slope=1.0,                    # log-log slope of time vs faces / vs covered pixels
    compile_s=5.0,                # standard soft/hard fwd and fwd+bwd compile ≤ 5 s (issue 12)
    traces=1,
    pose_fit_s=3.0,
)


def _target(name, description, value, target, unit, passed, detail=None):
    return {"name": name, "description": description, "value": value, "target": target,
            "unit": unit, "passed": passed, "detail": detail}


def _ok(c, k):
    return c is not None and c.get("status") == "ok" and k in c


def evaluate_targets(runner, results: dict) -> list:
    """All targets, in report order, from `runner.cases` and the `recompile` / `fit` results."""
    a = runner.args
    F, S = a.std_faces, a.std_size
    hard = runner.cases.get(case_key("hard", None, F, S, 1))
    soft = runner.cases.get(case_key("soft", 1e-4, F, S, 1))
    std = f"{F:,} faces, {S}², batch 1"
    scaling = results.setdefault("scaling", {})
    scaling["faces"] = faces_scaling(runner.cases, S)
    scaling["coverage"] = coverage_scaling(runner.cases, F, S)
    return [_hard_vs_llvmpipe(hard, std, runner.gl),
            *_soft_targets(soft, std),
            *_faces_slope_targets(scaling["faces"], S),
            *_coverage_slope_targets(scaling["coverage"], F, S),
            _soft_ratio(soft, std),
            _soft_1e5(runner.cases.get(case_key("soft", 1e-5, F, S, 1)), std),
            _compile_time(hard, soft, std),
            _lm_step_compile(results.get("fit")),
            _no_recompiles(results.get("recompile")),
            _pose_fit_time(results.get("fit")),
            *_startup_targets(results.get("startup"))]


def _soft_ratio(soft, std):
    if _ok(soft, "fwd_bwd") and _ok(soft, "fwd"):
        v = soft["fwd_bwd"]["min_s"] / soft["fwd"]["min_s"]
        return _target("soft_fwd_bwd_over_fwd", f"soft (σ=γ=1e-4) fwd+bwd ≤ 2× its forward "
                       f"({std})", v, TARGETS["soft_bwd_ratio"], "×",
                       v <= TARGETS["soft_bwd_ratio"],
                       {"fwd_ms": soft["fwd"]["min_s"] * 1e3,
                        "fwd_bwd_ms": soft["fwd_bwd"]["min_s"] * 1e3})
    return _target("soft_fwd_bwd_over_fwd", "soft fwd+bwd ≤ 2× its forward", None,
                   TARGETS["soft_bwd_ratio"], "×", None, "not measured")


def _soft_1e5(c, std):
    if _ok(c, "fwd_bwd"):
        t = c["fwd_bwd"]["min_s"]
        return _target("soft_1e-5_fwd_bwd_time", f"soft σ=γ=1e-5 fwd+bwd ≤ 60 ms ({std})",
                       t * 1e3, TARGETS["soft_1e5_fwd_bwd_s"] * 1e3, "ms",
                       t <= TARGETS["soft_1e5_fwd_bwd_s"])
    return _target("soft_1e-5_fwd_bwd_time", "soft σ=γ=1e-5 fwd+bwd ≤ 60 ms", None,
                   TARGETS["soft_1e5_fwd_bwd_s"] * 1e3, "ms", None,
                   "not measured (--sigmas with 1e-5 and --targets)")


def _lm_step_compile(fit):
    pose = (fit or {}).get("pose") or {}
    if "step_compile_s" in pose:
        v = pose["step_compile_s"]
        return _target("lm_step_compile", "the pose fit's LM step compiles in ≤ 5 s", v,
                       TARGETS["lm_step_compile_s"], "s", v <= TARGETS["lm_step_compile_s"],
                       {"compile_total_s": pose.get("compile_total_s"),
                        "longest_compile": pose.get("longest_compile")})
    return _target("lm_step_compile", "the pose fit's LM step compiles in ≤ 5 s", None,
                   TARGETS["lm_step_compile_s"], "s", None, "not measured (run with --fit)")


def _startup_targets(st) -> list:
    """Cold/warm processes with the persistent cache (`--startup`, benchmarks/startup.py)."""
    specs = (("pose_fit_warm", "pose_fit", "warm", "pose fit at 128² with a warm cache ≤ 3 s",
              TARGETS["pose_fit_warm_s"]),
             ("pose_fit_cold", "pose_fit", "cold", "pose fit at 128² with an empty cache ≤ 10 s",
              TARGETS["pose_fit_cold_s"]),
             ("demo_warm", "demo", "warm", "`diffrast demo` with a warm cache ≤ 10 s",
              TARGETS["demo_warm_s"]))
    out = []
    for name, cmd, which, text, limit in specs:
        rec = ((st or {}).get(cmd) or {}).get(which) or {}
        if "reported_s" not in rec:
            out.append(_target(name, text, None, limit, "s", None,
                               rec.get("error", "not measured (run with --startup)")))
            continue
        v = rec["reported_s"]
        ok = v <= limit and rec.get("returncode") == 0 and rec.get("converged", True)
        out.append(_target(name, text + " (the command's own time; process wall in detail)",
                           v, limit, "s", ok, {"process_wall_s": rec["wall_s"],
                                               "steps": rec.get("steps")}))
    return out


def _hard_vs_llvmpipe(hard, std, gl):
    if _ok(hard, "fwd_bwd") and "min_s" in (hard.get("llvmpipe") or {}):
        v = hard["fwd_bwd"]["min_s"] / hard["llvmpipe"]["min_s"]
        return _target("hard_fwd_bwd_vs_llvmpipe",
                       f"hard fwd+bwd ≤ {TARGETS['hard_vs_llvmpipe']}× llvmpipe forward ({std})",
                       v, TARGETS["hard_vs_llvmpipe"], "×", v <= TARGETS["hard_vs_llvmpipe"],
                       {"diffrast_fwd_bwd_min_s": hard["fwd_bwd"]["min_s"],
                        "llvmpipe_fwd_min_s": hard["llvmpipe"]["min_s"]})
    return _target("hard_fwd_bwd_vs_llvmpipe",
                   f"hard fwd+bwd ≤ {TARGETS['hard_vs_llvmpipe']}× llvmpipe forward ({std})",
                   None, TARGETS["hard_vs_llvmpipe"], "×", None,
                   "not measured" + ("" if gl.enabled else
                                     f" (llvmpipe unavailable: {gl.reason})"))


def _soft_targets(soft, std) -> list:
    """Time, speed-up over PyTorch3D CPU and peak memory of the standard soft case."""
    if not _ok(soft, "fwd_bwd"):
        return [_target(n, f"{d} ({std})", None, None, u, None, "not measured")
                for n, d, u in (
                    ("soft_fwd_bwd_time", "soft fwd+bwd ≤ 150 ms", "ms"),
                    ("soft_vs_pytorch3d_cpu", "soft ≥ 100× faster than PyTorch3D CPU", "×"),
                    ("soft_peak_memory", "soft fwd+bwd peak memory ≤ 500 MB", "MB"))]
    t = soft["fwd_bwd"]["min_s"]
    sp = PYTORCH3D_CPU_FWD_BWD_S / t
    m = soft["fwd_bwd"]["memory"].get("total_bytes")
    r = soft["fwd_bwd"]["rss_peak_delta_bytes"]
    peak = max(m or 0, r or 0)
    return [
        _target("soft_fwd_bwd_time", f"soft (σ=γ=1e-4) fwd+bwd ≤ 150 ms ({std})",
                t * 1e3, TARGETS["soft_fwd_bwd_s"] * 1e3, "ms", t <= TARGETS["soft_fwd_bwd_s"],
                {"median_ms": soft["fwd_bwd"]["median_s"] * 1e3}),
        _target("soft_vs_pytorch3d_cpu",
                f"soft fwd+bwd ≥ 100× faster than PyTorch3D CPU "
                f"({PYTORCH3D_CPU_FWD_BWD_S:g} s)", sp,
                TARGETS["soft_speedup_vs_pytorch3d"], "×",
                sp >= TARGETS["soft_speedup_vs_pytorch3d"], {"source": PYTORCH3D_CPU_SOURCE}),
        _target("soft_peak_memory",
                "soft fwd+bwd peak memory ≤ 500 MB (max of compiled "
                "temp+arg+out and RSS peak delta)", peak / 1e6,
                TARGETS["soft_peak_memory_bytes"] / 1e6, "MB",
                peak <= TARGETS["soft_peak_memory_bytes"],
                {"compiled_total_MB": (m or 0) / 1e6, "rss_peak_delta_MB": r / 1e6,
                 "rss_method": soft["fwd_bwd"].get("rss_method")}),
    ]


def faces_scaling(cases: dict, S: int) -> dict:
    """Time vs faces at S², batch 1, radius 1 (fixed screen coverage): per "<mode> <pass>"
    series, the (faces, min time) points and their log-log slope."""
    fs = {}
    for (mode, sigma, faces, size, batch, radius, _), c in sorted(cases.items(),
                                                                key=lambda kv: str(kv[0])):
        if size == S and batch == 1 and radius == 1.0 and c["status"] == "ok":
            for k in ("fwd", "fwd_bwd"):
                if k in c:
                    fs.setdefault(f"{mode_label(mode, sigma)} {k}", []).append(
                        (faces, c[k]["min_s"]))
    for label in list(fs):
        pts = sorted(fs[label])
        fs[label] = {"points": pts, "slope": loglog_slope(*zip(*pts)) if len(pts) > 1 else None}
    return fs


def _faces_slope_targets(fs: dict, S: int) -> list:
    out = []
    for label, d in sorted(fs.items()):
        if label.endswith("fwd_bwd"):
            s = d["slope"]
            out.append(_target(f"faces_slope[{label}]", f"log-log slope of {label} time vs faces "
                               f"at {S}², fixed coverage ≤ 1.0", s, TARGETS["slope"], "",
                               None if s is None else s <= TARGETS["slope"],
                               {"faces": [p[0] for p in d["points"]]}))
    return out or [_target("faces_slope", "time vs faces slope ≤ 1.0", None, 1.0, "", None,
                           f"not measured (needs ≥ 2 face counts at {S}²)")]


def coverage_scaling(cases: dict, F: int, S: int) -> dict:
    """Fwd+bwd time vs covered pixels (radius sweep at F faces, S², batch 1): per mode, the
    (radius, covered pixels, min time) points and their log-log slope."""
    cs = {}
    for (mode, sigma, faces, size, batch, radius, _), c in cases.items():
        if faces == F and size == S and batch == 1 and c["status"] == "ok" and "fwd_bwd" in c \
                and "covered_pixels" in c:
            cs.setdefault(mode_label(mode, sigma), []).append(
                (radius, c["covered_pixels"], c["fwd_bwd"]["min_s"]))
    for label in list(cs):
        pts = sorted(cs[label])
        slope = loglog_slope([p[1] for p in pts], [p[2] for p in pts]) if len(pts) > 1 else None
        cs[label] = {"points": pts, "slope": slope}
    return cs


def _coverage_slope_targets(cs: dict, F: int, S: int) -> list:
    out = [_target(f"coverage_slope[{label} fwd_bwd]",
                   f"log-log slope of {label} fwd+bwd time vs covered pixels "
                   f"({F:,} faces, {S}², radius sweep) ≤ 1.0", d["slope"],
                   TARGETS["slope"], "", d["slope"] <= TARGETS["slope"],
                   {"radius, covered px, s": d["points"]})
           for label, d in cs.items() if len(d["points"]) > 1]
    return out or [_target("coverage_slope", "time vs covered pixels slope ≤ 1.0", None, 1.0,
                           "", None, "not measured (run with --targets)")]


def _compile_time(hard, soft, std):
    comp = {}
    for lab, c in (("hard", hard), ("soft(1e-4)", soft)):
        for k in ("fwd", "fwd_bwd"):
            if _ok(c, k):
                comp[f"{lab} {k}"] = c[k]["compile_s"]
    limit = TARGETS["compile_s"]
    if not comp:
        return _target("compile_time", f"compile ≤ {limit:g} s", None, limit, "s", None,
                       "not measured")
    worst = max(comp.values())
    return _target("compile_time", f"compile ≤ {limit:g} s (worst of the standard cases, {std})",
                   worst, TARGETS["compile_s"], "s", worst <= TARGETS["compile_s"], comp)


def _no_recompiles(rc):
    if rc and "traces" in rc:
        return _target("no_recompiles",
                       "changing σ, γ, lights or materials never recompiles (traces of "
                       "one jitted fwd+bwd)", rc["traces"], TARGETS["traces"], "traces",
                       rc["traces"] == 1 and rc["backend_compiles_after_first_call"] == 0,
                       {"changes": rc["changes"],
                        "backend_compiles_after_first_call":
                            rc["backend_compiles_after_first_call"]})
    return _target("no_recompiles", "changing σ, γ, lights or materials never recompiles",
                   None, 1, "traces", None,
                   (rc or {}).get("error", "not measured (run with --targets)"))


def _pose_fit_time(fit):
    if fit and "pose" in fit and "wall_s_including_compile" in fit["pose"]:
        w = fit["pose"]["wall_s_including_compile"]
        return _target("pose_fit_time", "6-DoF pose fit at 128² in one process ≤ 3 s wall "
                       "(incl. compile, no persistent cache), converged", w, TARGETS["pose_fit_s"], "s",
                       w <= TARGETS["pose_fit_s"] and fit["pose"]["converged"],
                       {k: fit["pose"].get(k) for k in ("warm_wall_s", "steps", "converged",
                                                        "final_rotation_error_rad",
                                                        "final_translation_error")})
    return _target("pose_fit_time", "6-DoF pose fit at 128² ≤ 3 s wall (incl. compile)",
                   None, 3.0, "s", None,
                   (fit or {}).get("error", "not measured (run with --fit)"))
