"""Is a pose fit's loss continuous? The loss along the negative gradient from one trial's start
pose of `benchmarks.pose_success`, against its linearisation, in float64.

    python -m benchmarks.loss_jump [--mesh lmo1@2000] [--level 30] [--seed 1003] [--fade]
        [--size 64] [-o FILE.json]

The objective is the one `pose_success`'s `lm-soft` fit builds (6-DoF `Rigid` pose, soft
σ = 1e-4, γ = 1e-3, the target rendered at the true pose with its alpha as the mask; `--fade`
as `lm-soft+fade`). For each step `s` along `d = −∇L/‖∇L‖` it prints `L(y0 + s·d) − L(y0)`
and the linear prediction `s·∇L·d`; where they part by far more than curvature explains, the
loss jumps. For the largest such gap it prints the pixels whose colour changes most between
the two steps on either side, with their coverage. The seeds are `pose_success`'s (level 30:
seed 1000 + trial).
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import pathlib
import sys

import numpy as np

STEPS = (1e-6, 1e-5, 1e-4, 3e-4, 1e-3, 3e-3, 1e-2)


def probe(mesh_name: str, level: str, seed: int, fade: bool, size: int) -> dict:
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    import diffrast as dr
    import fitting as ft
    from benchmarks import pose_success as ps

    m = ps.mesh(mesh_name)
    if m is None:
        raise FileNotFoundError(f"--mesh {mesh_name}: no data in {ps.DATA}")
    scene = ps.scene_for(m, size)
    target_pose, initial_pose = ps.trial_poses(level, seed)
    soft = dr.RenderSettings(mode="soft", sigma=1e-4, gamma=1e-3)
    out = dr.render(dataclasses.replace(scene, model=target_pose), soft)
    rgb = ft.losses.fade_to_background(out.rgb, out.alpha, soft.background) if fade else out.rgb
    params = ft.Params.create(dataclasses.replace(scene, model=initial_pose),
                              ft.Free(lambda s: s.model, ft.Rigid))
    objective = ft.Objective.create(params, [ft.Target(rgb, mask=out.alpha)], soft,
                                    fade=fade)
    loss = jax.jit(lambda y: ft.losses.sum_of_squares(ft.residual_fn(y, objective)[0]))
    y0 = jnp.asarray(params.y0())
    l0, g = float(loss(y0)), np.asarray(jax.grad(loss)(y0))
    d = -g / np.linalg.norm(g)
    rows = [{"step": s, "change": float(loss(y0 + s * d)) - l0, "linear": s * float(g @ d)}
            for s in STEPS]
    # The largest gap between two neighbouring steps, beyond the linear prediction.
    gaps = [abs((b["change"] - a["change"]) - (b["linear"] - a["linear"]))
            for a, b in itertools.pairwise(rows)]
    k = int(np.argmax(gaps))
    ra, rb = (dr.render(params.scene_at(y0 + rows[i]["step"] * d), soft) for i in (k, k + 1))
    colour = np.abs(np.asarray(ra.rgb) - np.asarray(rb.rgb)).sum(-1)
    pixels = [{"row": int(i // size), "col": int(i % size), "colour_change": float(colour.flat[i]),
               "coverage": float(np.asarray(ra.alpha).flat[i])}
              for i in np.argsort(-colour.ravel())[:4]]
    return {"mesh": mesh_name, "level": level, "seed": seed, "fade": fade, "size": size,
            "loss": l0, "rows": rows, "gap_between": [rows[k]["step"], rows[k + 1]["step"]],
            "pixels": pixels}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mesh", default="lmo1@2000", help="builtin, lmoN or lmoN@FACES")
    p.add_argument("--level", default="30", help="rotation level (degrees or uniform)")
    p.add_argument("--seed", type=int, default=1003, help="trial seed (1003)")
    p.add_argument("--fade", action="store_true", help="compare faded colours")
    p.add_argument("--size", type=int, default=64, help="image size (64)")
    p.add_argument("-o", "--output", help="also write the figures as JSON")
    args = p.parse_args(argv)
    try:
        r = probe(args.mesh, args.level, args.seed, args.fade, args.size)
    except (ValueError, FileNotFoundError) as e:
        p.error(str(e))
    print(f"{r['mesh']} level {r['level']} seed {r['seed']} fade {r['fade']}: "
          f"L(y0) = {r['loss']:.6g}")
    print("| step | L(y0 + s·d) − L(y0) | linear |\n|---|---|---|")
    for row in r["rows"]:
        print(f"| {row['step']:g} | {row['change']:+.6g} | {row['linear']:+.6g} |")
    print(f"largest gap between steps {r['gap_between'][0]:g} and {r['gap_between'][1]:g}; "
          "pixels whose colour changes most there:")
    for px in r["pixels"]:
        print(f"  ({px['row']}, {px['col']}): colour change {px['colour_change']:.4f} "
              f"(RGB sum), coverage {px['coverage']:.4f}")
    if args.output:
        import diffrast as dr

        with dr.atomic_path(pathlib.Path(args.output)) as tmp:
            tmp.write_text(json.dumps(r, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
