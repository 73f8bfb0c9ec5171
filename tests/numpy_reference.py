"""The numpy half of the references in tests/gl_reference.py (read its docstring first).

Matrices with diffrast.transforms' conventions (`look_at_np`, `perspective_np`, `ortho_np`),
the illumination model in float64 (`illuminate_np`), the light/material parsing and input
validation shared with the OpenGL renderer, `raycast_reference`: a brute-force ray caster
(float64) that shares nothing with diffrast's code, and `soft_reference`: SoftRas'
aggregation by a loop over pixels and every face (float64). Importers use `gl_reference`, which
re-exports everything public here.
"""

from __future__ import annotations

import numpy as np

SHADINGS = ("flat", "gouraud", "phong")

__all__ = [
    "SHADINGS",
    "illuminate_np",
    "look_at_np",
    "ortho_np",
    "perspective_np",
    "raycast_reference",
    "soft_reference",
    "to_image8",
]

# --------------------------------------------------------------------------------------
# Small numpy helpers (matrices with the same conventions as diffrast.transforms)
# --------------------------------------------------------------------------------------


def _normalize(v, axis=-1):
    n = np.linalg.norm(v, axis=axis, keepdims=True)
    return v / np.where(n > 0, n, 1.0)


def look_at_np(eye, target, up) -> np.ndarray:
    """gluLookAt: rows u, v, n of the camera basis times T(−eye)."""
    eye, target, up = (np.asarray(a, np.float64) for a in (eye, target, up))
    n = _normalize(eye - target)
    u = _normalize(np.cross(up, n))
    v = np.cross(n, u)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3] = u, v, n
    m[:3, 3] = -m[:3, :3] @ eye
    return m


def perspective_np(fov_y_deg, aspect, near, far) -> np.ndarray:
    """gluPerspective (fov_y in degrees)."""
    f = 1.0 / np.tan(np.deg2rad(fov_y_deg) / 2)
    return np.array([
        [f / aspect, 0, 0, 0],
        [0, f, 0, 0],
        [0, 0, (far + near) / (near - far), 2 * far * near / (near - far)],
        [0, 0, -1, 0],
    ], np.float64)


def ortho_np(left, right, bottom, top, near, far) -> np.ndarray:
    """glOrtho."""
    return np.array([
        [2 / (right - left), 0, 0, -(right + left) / (right - left)],
        [0, 2 / (top - bottom), 0, -(top + bottom) / (top - bottom)],
        [0, 0, -2 / (far - near), -(far + near) / (far - near)],
        [0, 0, 0, 1],
    ], np.float64)


def to_image8(rgb) -> np.ndarray:
    """round(255·C) as uint8 (DESIGN.md's 8-bit output)."""
    return np.round(255.0 * np.clip(np.asarray(rgb, np.float64), 0, 1)).astype(np.uint8)


def _parse_lights(lights):
    """Split the light dicts into (ambient I[K,3], point (pos, I, att), directional (L, I))."""
    amb, pts_p, pts_i, pts_a, dirs_l, dirs_i = [], [], [], [], [], []
    for k, light in enumerate(lights or ()):
        kind = light.get("type")
        rgb = np.asarray(light.get("color", (1.0, 1.0, 1.0)), np.float64).reshape(3)
        rgb = rgb * float(np.asarray(light.get("intensity", 1.0)))
        if kind == "ambient":
            amb.append(rgb)
        elif kind == "point":
            pts_p.append(np.asarray(light["position"], np.float64).reshape(3))
            pts_i.append(rgb)
            pts_a.append(np.asarray(light.get("attenuation", (1.0, 0.0, 0.0)),
                                    np.float64).reshape(3))
        elif kind == "directional":
            dirs_l.append(_normalize(np.asarray(light["direction"], np.float64).reshape(3)))
            dirs_i.append(rgb)
        else:
            raise ValueError(f"lights[{k}]['type'] must be 'ambient', 'point' or "
                             f"'directional'; got {kind!r}")

    def arr(x):
        return np.asarray(x, np.float64).reshape(-1, 3)

    return (arr(amb), (arr(pts_p), arr(pts_i), arr(pts_a)), (arr(dirs_l), arr(dirs_i)))


def _parse_material(material):
    m = dict(material)
    spec = m.get("specular", "blinn")
    if spec not in ("blinn", "phong"):
        raise ValueError(f"material['specular'] must be 'blinn' or 'phong'; got {spec!r}")
    return dict(
        color=np.asarray(m.get("color", (0.7, 0.7, 0.7)), np.float64).reshape(3),
        ka=float(np.asarray(m.get("ka", 0.1))),
        kd=float(np.asarray(m.get("kd", 0.7))),
        ks=float(np.asarray(m.get("ks", 0.4))),
        shininess=float(np.asarray(m.get("shininess", 32.0))),
        specular=spec,
    )


def illuminate_np(points, normals, eye, c_obj, material, lights, *, two_sided=False):
    """The illumination model in float64 numpy, [N, 3] in → [N, 3] clamped RGB out.

    `eye`: the eye point [3], or a homogeneous viewer [4] ((eye, 1), or (d, 0) for an
    orthographic viewer at infinity in direction d: E = d everywhere).

    `normals` are normalised here. With `two_sided`, N is flipped where N·E < 0.
    """
    mat = _parse_material(material)
    (amb, (pp, pi, pa), (dl, di)) = _parse_lights(lights)
    p = np.asarray(points, np.float64).reshape(-1, 3)
    n = _normalize(np.asarray(normals, np.float64).reshape(-1, 3))
    c_obj = np.broadcast_to(np.asarray(c_obj, np.float64), p.shape)
    viewer = np.asarray(eye, np.float64).reshape(-1)
    if viewer.shape == (3,):
        viewer = np.append(viewer, 1.0)
    e = _normalize(viewer[None, :3] - viewer[3] * p)
    if two_sided:
        n = np.where((np.sum(n * e, -1) < 0)[:, None], -n, n)
    diffuse = np.zeros_like(p)
    specular = np.zeros_like(p)

    def add(l_vec, rgb, att):
        nonlocal diffuse, specular
        ndl = np.sum(n * l_vec, -1)
        if mat["specular"] == "blinn":
            cos_s = np.sum(_normalize(l_vec + e) * n, -1)
        else:
            r = 2 * n * ndl[:, None] - l_vec
            cos_s = np.sum(e * r, -1)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(ndl > 0, np.power(np.maximum(cos_s, 0.0), mat["shininess"]), 0.0)
        diffuse = diffuse + (mat["kd"] * np.maximum(ndl, 0.0) * att)[:, None] * rgb
        specular = specular + (mat["ks"] * s * att)[:, None] * rgb

    for pos, rgb, (c, lin, q) in zip(pp, pi, pa):
        to_l = pos - p
        d = np.linalg.norm(to_l, axis=-1)
        add(_normalize(to_l), rgb, 1.0 / (c + lin * d + q * d * d))
    for l_dir, rgb in zip(dl, di):
        add(np.broadcast_to(l_dir, p.shape), rgb, np.ones(p.shape[0]))
    c = c_obj * (mat["ka"] * amb.sum(0) + diffuse) + specular
    return np.clip(c, 0.0, 1.0)


def viewer_np(view, projection):
    """The homogeneous world-space viewer of a camera: (eye, 1) with eye = inverse(view)'s
    origin for a perspective projection (last row (0, 0, −1, 0)), (d, 0) with d =
    inverse(view)'s +z axis (towards the viewer) for an orthographic one (last row
    (0, 0, 0, 1))."""
    inv = np.linalg.inv(np.asarray(view, np.float64).reshape(4, 4))
    last = np.asarray(projection, np.float64).reshape(4, 4)[3]
    if np.allclose(last, [0, 0, 0, 1]):
        d = inv[:3, 2]
        return np.append(d / np.linalg.norm(d), 0.0)
    if np.allclose(last, [0, 0, -1, 0]):
        return np.append(inv[:3, 3], 1.0)
    raise ValueError(f"viewer_np: not a glFrustum/glOrtho projection (last row {last})")


def _prepare(vertices, faces, normals, colors, model, view, material, shading, projection):
    """Common input validation; returns float64 arrays and derived world quantities
    (`eye` is the homogeneous viewer, `viewer_np`)."""
    if shading not in SHADINGS:
        raise ValueError(f"shading must be one of {SHADINGS}; got {shading!r}")
    v = np.asarray(vertices, np.float64).reshape(-1, 3)
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError("faces index out of range")
    mat = _parse_material(material)
    if colors is None:
        col = np.broadcast_to(mat["color"], v.shape).copy()
    else:
        col = np.asarray(colors, np.float64).reshape(-1, 3)
    if normals is None:
        if shading != "flat":
            raise ValueError(f"shading={shading!r} needs vertex normals")
        nrm = np.zeros_like(v)
    else:
        nrm = np.asarray(normals, np.float64).reshape(-1, 3)
    model = np.eye(4) if model is None else np.asarray(model, np.float64).reshape(4, 4)
    view = np.asarray(view, np.float64).reshape(4, 4)
    normal_matrix = np.linalg.inv(model[:3, :3]).T
    eye = viewer_np(view, projection)
    return v, f, nrm, col, model, view, normal_matrix, eye


# --------------------------------------------------------------------------------------
# Brute-force numpy ray caster (the second, GL-free reference)
# --------------------------------------------------------------------------------------


def raycast_reference(*, vertices, faces, normals=None, colors=None, model=None, view,
                      projection, width, height, lights, material, shading="phong",
                      cull_backfaces=True, background=(0.0, 0.0, 0.0), chunk=32):
    """Same arguments and result as `render_gl`, by ray casting in float64 numpy.

    One ray per pixel centre from the unprojected near point (z_ndc = −1) to the far point
    (z_ndc = +1), so the ray parameter t ∈ [0, 1] is exactly the clip volume in depth
    (x/y outside the image never get a ray). Möller–Trumbore against every face (loop over
    chunks of faces, vectorised over pixels); nearest t wins, ties keep the smaller face
    index (GL_LESS). Back faces (det <= 0, i.e. CW on screen) are skipped when culling.
    Edges are inclusive (no top-left rule): only exact ties on an edge can differ from GL.
    """
    v, f, nrm, col, model, view, normal_matrix, eye = _prepare(
        vertices, faces, normals, colors, model, view, material, shading, projection)
    proj = np.asarray(projection, np.float64).reshape(4, 4)
    width, height = int(width), int(height)
    bg = np.asarray(background, np.float64).reshape(3)
    two_sided = not cull_backfaces

    w = v @ model[:3, :3].T + model[:3, 3]  # world vertices
    vp = proj @ view
    inv_vp = np.linalg.inv(vp)
    cols, rows = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    x_ndc = 2.0 * cols / width - 1.0
    y_ndc = 2.0 * (height - rows) / height - 1.0  # image row → window y (flipped)

    def unproject(z):
        h = np.stack([x_ndc, y_ndc, np.full_like(x_ndc, z), np.ones_like(x_ndc)], -1)
        p = h.reshape(-1, 4) @ inv_vp.T
        return p[:, :3] / p[:, 3:4]

    origin = unproject(-1.0)
    direction = unproject(1.0) - origin  # t ∈ [0, 1] spans near → far
    npix = origin.shape[0]
    best_t = np.full(npix, np.inf)
    best_f = np.full(npix, -1, np.int64)
    best_u = np.zeros(npix)
    best_v = np.zeros(npix)

    w0_all, w1_all, w2_all = w[f[:, 0]], w[f[:, 1]], w[f[:, 2]]
    for s in range(0, len(f), chunk):
        w0, w1, w2 = w0_all[s:s + chunk], w1_all[s:s + chunk], w2_all[s:s + chunk]
        e1 = (w1 - w0)[None]  # [1, C, 3]
        e2 = (w2 - w0)[None]
        d = direction[:, None, :]  # [N, 1, 3]
        pvec = np.cross(d, e2)  # [N, C, 3]
        det = np.sum(e1 * pvec, -1)  # [N, C]; det = −d·(e1×e2): > 0 ⇔ front (CCW)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            tvec = origin[:, None, :] - w0[None]
            u = np.sum(tvec * pvec, -1) * inv
            qvec = np.cross(tvec, e1)
            vv = np.sum(d * qvec, -1) * inv
            t = np.sum(e2 * qvec, -1) * inv
        ok = (det != 0) & (u >= 0) & (vv >= 0) & (u + vv <= 1) & (t >= 0) & (t <= 1)
        if cull_backfaces:
            ok &= det > 0
        t = np.where(ok, t, np.inf)
        k = np.argmin(t, axis=1)  # first minimum → smaller face index on ties
        tk = t[np.arange(npix), k]
        better = tk < best_t
        best_t = np.where(better, tk, best_t)
        best_f = np.where(better, s + k, best_f)
        best_u = np.where(better, u[np.arange(npix), k], best_u)
        best_v = np.where(better, vv[np.arange(npix), k], best_v)

    hit = best_f >= 0
    idx = np.nonzero(hit)[0]
    fh = f[best_f[idx]]  # [M, 3] vertex indices of the hit faces
    b = np.stack([1.0 - best_u[idx] - best_v[idx], best_u[idx], best_v[idx]], -1)  # [M, 3]
    p_hit = origin[idx] + best_t[idx, None] * direction[idx]

    rgb = np.broadcast_to(bg, (npix, 3)).copy()
    if len(idx):
        if shading == "flat":
            fw0, fw1, fw2 = w0_all[best_f[idx]], w1_all[best_f[idx]], w2_all[best_f[idx]]
            n_face = np.cross(fw1 - fw0, fw2 - fw1)
            centroid = (fw0 + fw1 + fw2) / 3.0
            c_face = col[fh].mean(axis=1)
            shade = illuminate_np(centroid, n_face, eye, c_face, material, lights,
                                  two_sided=two_sided)
        else:
            n_world = _normalize(nrm @ normal_matrix.T)  # unit world vertex normals
            if shading == "gouraud":
                c_vert = illuminate_np(w, n_world, eye, col, material, lights,
                                       two_sided=two_sided)
                shade = np.einsum("mk,mkc->mc", b, c_vert[fh])
            else:
                n_pix = np.einsum("mk,mkc->mc", b, n_world[fh])
                c_pix = np.einsum("mk,mkc->mc", b, col[fh])
                shade = illuminate_np(p_hit, n_pix, eye, c_pix, material, lights,
                                      two_sided=two_sided)
        rgb[idx] = shade

    depth = np.ones(npix)
    if len(idx):
        clip = np.concatenate([p_hit, np.ones((len(idx), 1))], 1) @ vp.T
        depth[idx] = (clip[:, 2] / clip[:, 3] + 1.0) / 2.0
    face_id = np.where(hit, best_f, -1)
    return dict(rgb=rgb.reshape(height, width, 3).astype(np.float32),
                mask=hit.reshape(height, width),
                depth=depth.reshape(height, width).astype(np.float32),
                face_id=face_id.reshape(height, width).astype(np.int32))


# --------------------------------------------------------------------------------------
# SoftRas by brute force: every pixel against every face (the soft renderer's reference)
# --------------------------------------------------------------------------------------


def _segment_dist2_np(p, a, b):
    e = b - a
    t = np.clip(np.dot(p - a, e) / max(np.dot(e, e), 1e-300), 0.0, 1.0)
    q = a + t * e - p
    return float(np.dot(q, q))


def soft_reference(*, vertices, faces, normals=None, colors=None, model=None, view, projection,
                   near, far, width, height, lights, material, shading="phong", sigma, gamma,
                   eps=1e-4, background=(0.0, 0.0, 0.0), background_depth=1e-3):
    """SoftRas' soft z-buffer (Liu et al. 2019) over every (pixel, face) pair, float64.

    Back faces (clockwise in the window) are culled; every face must lie inside the view
    volume (no clipping here). Per pair: `d` the distance in pixels from the pixel centre
    (`(col + 0.5, H − row − 0.5)` in the window) to the projected triangle, signed `+` inside;
    `D = sigmoid(±d²·(2/min(W, H))²/σ)`, kept as `D' = (D − eps)/(1 − eps)` where `D ≥ eps`;
    screen barycentrics clamped onto the triangle and renormalised for pixels outside,
    then perspective-corrected; `z = (far − depth)/(far − near)`; the colour is the
    illumination model at the interpolated point (`shading`: flat at the face centroid with
    the face normal, Gouraud interpolating vertex colours, Phong per pair). Per pixel:
    `w_j = D'_j·exp((z_j − z_max)/γ)`, `w_b = exp((ε − z_max)/γ)`,
    `rgb = (Σ w_j c_j + w_b·bg)/(Σ w_j + w_b)`, `alpha = 1 − Π (1 − D'_j)`, `depth` and
    `normal` the `w`-weighted means (normal normalised; 0 where no pair).

    Returns `(rgb [H W 3], alpha [H W], depth [H W], normal [H W 3])`.
    """
    v, f, nrm, col, model, view, normal_matrix, eye = _prepare(
        vertices, faces, normals, colors, model, view, material, shading, projection)
    proj = np.asarray(projection, np.float64).reshape(4, 4)
    width, height = int(width), int(height)
    near, far = float(near), float(far)
    bg = np.asarray(background, np.float64).reshape(3)
    wv = v @ model[:3, :3].T + model[:3, 3]  # world vertices
    clip = np.c_[wv, np.ones(len(wv))] @ (proj @ view).T
    if np.any(clip[:, 3] <= 0) or np.any(np.abs(clip[:, :3]) > clip[:, 3:4]):
        raise ValueError("soft_reference: every vertex must lie inside the view volume")
    ndc = clip[:, :3] / clip[:, 3:4]
    win = np.stack([(ndc[:, 0] + 1) * width / 2, (ndc[:, 1] + 1) * height / 2], -1)
    depth_v = -(np.c_[wv, np.ones(len(wv))] @ view.T)[:, 2]  # eye-space depth
    n_world = _normalize(nrm @ normal_matrix.T) if shading != "flat" else None
    if shading == "gouraud":
        c_vert = illuminate_np(wv, n_world, eye, col, material, lights)
    scale = (2.0 / min(width, height)) ** 2
    rgb = np.zeros((height, width, 3))
    alpha = np.zeros((height, width))
    depth = np.zeros((height, width))
    normal = np.zeros((height, width, 3))
    for row in range(height):
        for c in range(width):
            p = np.array([c + 0.5, height - row - 0.5])
            pairs = []  # (D', log(1 − D'), z, colour, depth, normal)
            for face in f:
                a, b, cc = win[face]
                area2 = (b[0] - a[0]) * (cc[1] - a[1]) - (b[1] - a[1]) * (cc[0] - a[0])
                if area2 <= 0:
                    continue  # clockwise: a back face
                e = [((cc[0] - b[0]) * (p[1] - b[1]) - (cc[1] - b[1]) * (p[0] - b[0])),
                     ((a[0] - cc[0]) * (p[1] - cc[1]) - (a[1] - cc[1]) * (p[0] - cc[0])),
                     ((b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]))]
                lam = np.array(e) / area2
                inside = bool(np.all(lam >= 0))
                d2 = min(_segment_dist2_np(p, a, b), _segment_dist2_np(p, b, cc),
                         _segment_dist2_np(p, cc, a))
                arg = (d2 if inside else -d2) * scale / sigma
                cov = (1.0 / (1.0 + np.exp(-arg)) if arg >= 0
                       else np.exp(arg) / (1.0 + np.exp(arg)))  # sigmoid, no overflow
                if cov < eps:
                    continue
                if not inside:
                    lam = np.maximum(lam, 0.0)
                    lam = lam / lam.sum()
                q = lam / clip[face, 3]
                bary = q / q.sum()
                z_ndc = float(lam @ ndc[face, 2])
                if not -1 <= z_ndc <= 1:
                    continue
                d = float(bary @ depth_v[face])
                point = bary @ wv[face]
                if shading == "flat":
                    fw = wv[face]
                    n = np.cross(fw[1] - fw[0], fw[2] - fw[1])
                    colour = illuminate_np(fw.mean(0), n, eye, col[face].mean(0), material,
                                           lights)[0]
                    n = _normalize(n)
                elif shading == "gouraud":
                    colour = bary @ c_vert[face]
                    n = _normalize(bary @ n_world[face])
                else:
                    n = bary @ n_world[face]
                    colour = illuminate_np(point, n, eye, bary @ col[face], material, lights)[0]
                    n = _normalize(n)
                pairs.append(((cov - eps) / (1 - eps), np.log1p(-cov) - np.log1p(-eps),
                              (far - d) / (far - near), colour, d, n))
            zmax = max([background_depth] + [z for _, _, z, _, _, _ in pairs])
            w_b = np.exp((background_depth - zmax) / gamma)
            num, den = w_b * bg, w_b
            dsum, nsum, log_unc = 0.0, np.zeros(3), 0.0
            for cov, lu, z, colour, d, n in pairs:
                w = cov * np.exp((z - zmax) / gamma)
                num, den = num + w * colour, den + w
                dsum, nsum, log_unc = dsum + w * d, nsum + w * n, log_unc + lu
            rgb[row, c] = num / den
            alpha[row, c] = -np.expm1(log_unc)
            wsum = den - w_b
            depth[row, c] = dsum / wsum if wsum > 0 else 0.0
            nn = np.linalg.norm(nsum)
            normal[row, c] = nsum / nn if nn > 0 else 0.0
    return rgb, alpha, depth, normal
