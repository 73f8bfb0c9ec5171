"""Tests for diffrast.io: mesh and image reading/writing, atomic writes, real data."""

import json
import pathlib
import struct
import zlib

import imageio.v3 as iio
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from PIL import Image
from scipy.spatial import cKDTree

from diffrast.io import load_image, load_image_levels, load_mesh, save_gif, save_image, save_mesh
from diffrast.mesh import Mesh, face_normals
from diffrast.primitives import default_object, icosphere

# --------------------------------------------------------------------------- helpers


def _canonical_triangles(faces: np.ndarray) -> set:
    """Faces as a set of index triples, each rotated to start at its smallest index (keeps the
    orientation, so a flipped triangle does not compare equal)."""
    out = set()
    for tri in faces.tolist():
        k = tri.index(min(tri))
        out.add(tuple(tri[k:] + tri[:k]))
    return out


def _assert_same_surface(loaded: Mesh, original: Mesh, atol=1e-6):
    """Same triangles up to vertex reordering/duplication: map each loaded vertex to the
    original vertex at the same position, then compare the sets of oriented triangles."""
    v_orig = np.asarray(original.vertices, np.float64)
    dist, index = cKDTree(v_orig).query(np.asarray(loaded.vertices, np.float64))
    assert dist.max() < atol, dist.max()
    remapped = index[np.asarray(loaded.faces)]
    assert _canonical_triangles(remapped) == _canonical_triangles(np.asarray(original.faces))
    return index


def _files(folder: pathlib.Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


def _png_chunk(kind: bytes, body: bytes) -> bytes:
    crc = zlib.crc32(kind + body) & 0xFFFFFFFF
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", crc)


def _filter_rows(raw: np.ndarray, bpp: int, kinds) -> bytes:
    """PNG-filter the rows of ``raw`` (``[h, stride]`` uint8), cycling through ``kinds``."""
    out, prev = [], np.zeros(raw.shape[1], dtype=np.int64)
    for y, row in enumerate(raw.astype(np.int64)):
        kind = kinds[y % len(kinds)]
        left = np.concatenate([np.zeros(bpp, np.int64), row[:-bpp]])
        upleft = np.concatenate([np.zeros(bpp, np.int64), prev[:-bpp]])
        if kind == 0:
            pred = 0
        elif kind == 1:
            pred = left
        elif kind == 2:
            pred = prev
        elif kind == 3:
            pred = (left + prev) // 2
        else:  # Paeth
            p = left + prev - upleft
            pa, pb, pc = np.abs(p - left), np.abs(p - prev), np.abs(p - upleft)
            pred = np.where((pa <= pb) & (pa <= pc), left, np.where(pb <= pc, prev, upleft))
        out.append(bytes([kind]) + ((row - pred) % 256).astype(np.uint8).tobytes())
        prev = row
    return b"".join(out)


ADAM7 = ((0, 0, 8, 8), (4, 0, 8, 8), (0, 4, 4, 8), (2, 0, 4, 4), (0, 2, 2, 4), (1, 0, 2, 2),
         (0, 1, 1, 2))  # fmt: skip


def _write_png16(path, image: np.ndarray, kinds=(0, 1, 2, 3, 4), interlace=False):
    """A minimal 16-bit PNG writer (Pillow cannot write 16-bit RGB): grey/GA/RGB/RGBA."""
    h, w, c = image.shape
    color_type = {1: 0, 2: 4, 3: 2, 4: 6}[c]
    bpp = 2 * c
    big_endian = image.astype(">u2").view(np.uint8).reshape(h, w, bpp)
    if interlace:
        data = b"".join(
            _filter_rows(big_endian[y0::dy, x0::dx].reshape(-(-(h - y0) // dy), -1), bpp, kinds)
            for x0, y0, dx, dy in ADAM7
            if w > x0 and h > y0
        )
    else:
        data = _filter_rows(big_endian.reshape(h, -1), bpp, kinds)
    header = struct.pack(">IIBBBBB", w, h, 16, color_type, 0, 0, int(interlace))
    blob = b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", header)
    blob += _png_chunk(b"IDAT", zlib.compress(data)) + _png_chunk(b"IEND", b"")
    pathlib.Path(path).write_bytes(blob)


# --------------------------------------------------------------------------- mesh round trips


@pytest.mark.parametrize("suffix", [".obj", ".ply", ".stl", ".off", ".glb", ".gltf"])
def test_mesh_round_trip(tmp_path, suffix):
    obj = default_object()
    path = tmp_path / f"object{suffix}"
    save_mesh(obj, path)
    loaded = load_mesh(path)
    assert loaded.vertices.dtype == jnp.float32 and loaded.faces.dtype == jnp.int32
    index = _assert_same_surface(loaded, obj)
    if suffix in (".obj", ".ply", ".glb", ".gltf"):  # formats with vertex colours and normals
        np.testing.assert_allclose(loaded.colors, np.asarray(obj.colors)[index], atol=0.5 / 255)
        np.testing.assert_allclose(loaded.normals, np.asarray(obj.normals)[index], atol=1e-5)
    else:  # STL and OFF store geometry only, so no normals are invented
        assert loaded.colors is None and loaded.normals is None
    assert _files(tmp_path) == [path.name]  # nothing else written, no temp file left


def test_load_mesh_dtype_and_process(tmp_path):
    path = tmp_path / "sphere.stl"
    save_mesh(icosphere(1), path)
    raw = load_mesh(path, dtype=jnp.float64)
    assert raw.vertices.dtype == jnp.float64
    assert raw.num_vertices == 3 * raw.num_faces  # STL stores every corner
    merged = load_mesh(path, process=True)
    assert merged.num_vertices == 42 and merged.num_faces == 80


def test_textured_mesh_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    sphere = icosphere(1)
    texture = np.round(rng.uniform(size=(8, 16, 3)) * 255) / 255  # exactly representable
    uvs = rng.uniform(size=(sphere.num_vertices, 2))
    textured = Mesh(sphere.vertices, sphere.faces, uvs=uvs, texture=texture)
    for suffix in (".glb", ".obj"):
        path = tmp_path / f"textured{suffix}"
        save_mesh(textured, path)
        loaded = load_mesh(path)
        index = _assert_same_surface(loaded, textured)
        np.testing.assert_allclose(loaded.uvs, uvs[index], atol=1e-6)
        np.testing.assert_allclose(loaded.texture, texture, atol=1e-6)  # top row first
    assert _files(tmp_path) == ["textured.glb", "textured.mtl", "textured.obj", "textured.png"]


def test_scene_geometries_sharing_a_texture_keep_it(tmp_path):
    rng = np.random.default_rng(1)
    pixels = rng.integers(0, 256, size=(4, 8, 3), dtype=np.uint8)
    material = trimesh.visual.material.SimpleMaterial(image=Image.fromarray(pixels))
    scene = trimesh.Scene()
    for k in range(2):
        box = trimesh.creation.box()
        box.visual = trimesh.visual.TextureVisuals(uv=rng.uniform(size=(8, 2)), material=material)
        scene.add_geometry(box, geom_name=f"box{k}",
                           transform=trimesh.transformations.translation_matrix([3.0 * k, 0, 0]))
    path = tmp_path / "shared.glb"
    path.write_bytes(scene.export(file_type="glb"))
    mesh = load_mesh(path)
    assert (mesh.num_vertices, mesh.num_faces) == (16, 24)
    assert mesh.uvs.shape == (16, 2)
    np.testing.assert_allclose(mesh.texture, pixels / 255, atol=1e-6)


def test_obj_quads_are_triangulated_and_normals_only_when_stored(tmp_path):
    quad = tmp_path / "quad.obj"
    quad.write_text("v 0 0 0\nv 2 0 0\nv 2 1 0\nv 0 1 0\nv 0 0 1\nf 1 2 3 4\nf 1 2 5\n")
    mesh = load_mesh(quad)
    assert mesh.num_faces == 3 and mesh.normals is None and mesh.colors is None
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    areas = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    assert areas.sum() == pytest.approx(2.0 + 1.0)  # the 2x1 quad plus the 2x1/2 triangle
    n = np.asarray(face_normals(mesh.vertices, mesh.faces))
    np.testing.assert_allclose(n[np.abs(v[f].mean(axis=1)[:, 2]) < 1e-9], [[0, 0, 1]] * 2)

    with_normals = tmp_path / "normals.obj"
    with_normals.write_text(
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nvn 0 0 1\nvn 0 0 1\nf 1//1 2//2 3//3\n"
    )
    np.testing.assert_allclose(load_mesh(with_normals).normals, [[0, 0, 1]] * 3)


def test_scene_is_flattened_with_node_transforms(tmp_path):
    box = trimesh.creation.box(extents=(1.0, 2.0, 3.0))
    box.visual.vertex_colors = [255, 0, 0, 255]
    sphere = trimesh.creation.icosphere(subdivisions=1, radius=0.5)
    sphere.visual.vertex_colors = [0, 0, 255, 255]
    rotate = trimesh.transformations.rotation_matrix(0.7, [1.0, 2.0, 0.5])
    move_box = trimesh.transformations.translation_matrix([3.0, 0.0, 0.0]) @ rotate
    move_sphere = trimesh.transformations.translation_matrix([0.0, -4.0, 1.0]) @ np.diag(
        [2.0, 2.0, 2.0, 1.0]
    )
    scene = trimesh.Scene()
    scene.add_geometry(box, geom_name="box", transform=move_box)
    scene.add_geometry(sphere, geom_name="sphere", transform=move_sphere)
    path = tmp_path / "scene.glb"
    path.write_bytes(scene.export(file_type="glb"))

    mesh = load_mesh(path, dtype=jnp.float64)
    assert mesh.num_faces == len(box.faces) + len(sphere.faces)
    expected = np.concatenate([box.copy().apply_transform(move_box).vertices,
                               sphere.copy().apply_transform(move_sphere).vertices])
    dist, index = cKDTree(np.asarray(mesh.vertices)).query(expected)
    assert dist.max() < 1e-6
    colors = np.asarray(mesh.colors)[index]
    np.testing.assert_allclose(colors[: len(box.vertices)], [[1, 0, 0]] * len(box.vertices))
    np.testing.assert_allclose(colors[len(box.vertices):], [[0, 0, 1]] * len(sphere.vertices))
    # transformed faces stay outward: the merged surface encloses both solids
    tm = trimesh.Trimesh(np.asarray(mesh.vertices), np.asarray(mesh.faces), process=True)
    assert tm.volume == pytest.approx(box.volume + 8 * sphere.volume, rel=1e-6)


def test_load_mesh_errors_name_the_path(tmp_path):
    missing = tmp_path / "missing.obj"
    with pytest.raises(FileNotFoundError, match="missing.obj"):
        load_mesh(missing)
    points = tmp_path / "points.obj"
    points.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    with pytest.raises(ValueError, match=r"points\.obj.*no triangles"):
        load_mesh(points)
    garbage = tmp_path / "garbage.ply"
    garbage.write_bytes(b"this is not a ply file\x00\x01")
    with pytest.raises(ValueError, match=r"garbage\.ply"):
        load_mesh(garbage)
    with pytest.raises(ValueError, match=r"unknown format '\.xyz'"):
        save_mesh(icosphere(0), tmp_path / "sphere.xyz")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        save_mesh(icosphere(0), tmp_path / "no" / "such" / "dir.ply")


BAD_OBJ = {
    "index 0": ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n",
                r"zero\.obj' line 4: face index 0 is invalid \(OBJ indices start at 1"),
    "index past the end": ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 9\n",
                           r"line 5: face index 9 is out of range \(the file has 3 vertices\)"),
    "negative past the start": ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1/1 2/2 -7/3\n",
                                r"line 4: face index -7 is out of range \(only 3 vertices "
                                r"precede it\)"),
    "nan vertex": ("v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n",
                   r"zero\.obj': Mesh\(vertices=\.\.\.\) must be finite; got NaN/inf at 1 "
                   r"vertex, the first at vertex 1: \[nan, 0\.0, 0\.0\]"),
    "inf vertex": ("v 0 0 0\nv 1 0 0\nv 0 inf 0\nf 1 2 3\n", r"must be finite.*vertex 2"),
    "empty file": ("", r"zero\.obj' contains no triangles"),
    "only lines": ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\nl 2 3\n", r"contains no triangles"),
}  # fmt: skip


@pytest.mark.parametrize("case", BAD_OBJ)
def test_bad_obj_files_are_rejected_with_file_and_line(tmp_path, case):
    text, pattern = BAD_OBJ[case]
    path = tmp_path / "zero.obj"
    path.write_text(text)
    with pytest.raises(ValueError, match=pattern):
        load_mesh(path)


def test_obj_negative_indices_and_pentagons_are_fine(tmp_path):
    """Relative (negative) OBJ indices are valid; a pentagon becomes a 3-triangle fan."""
    path = tmp_path / "penta.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0.5 1.5 0\nv 0 1 0\nf -5 -4 -3 -2 -1\n")
    mesh = load_mesh(path)
    np.testing.assert_array_equal(mesh.faces, [[0, 1, 2], [0, 2, 3], [0, 3, 4]])


def test_nan_vertex_in_a_ply_is_rejected(tmp_path):
    path = tmp_path / "bad.ply"
    tm = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, np.nan, 0]], [[0, 1, 2]], process=False)
    path.write_bytes(tm.export(file_type="ply"))
    with pytest.raises(ValueError, match=r"bad\.ply': Mesh\(vertices=\.\.\.\) must be finite"):
        load_mesh(path)


# --------------------------------------------------------------------------- atomic writes


def test_atomic_write_replaces_and_leaves_no_temp_files(tmp_path):
    path = tmp_path / "mesh.ply"
    save_mesh(icosphere(0), path)
    path.chmod(0o640)
    save_mesh(icosphere(2), path)
    assert load_mesh(path).num_faces == 320  # replaced
    assert path.stat().st_mode & 0o777 == 0o640  # keeps the mode of the replaced file
    image = tmp_path / "image.png"
    save_image(image, np.zeros((4, 4, 3)))
    save_image(image, np.ones((4, 4, 3)))
    np.testing.assert_array_equal(load_image(image), 1.0)
    assert _files(tmp_path) == ["image.png", "mesh.ply"]


def test_failed_write_keeps_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "mesh.ply"
    save_mesh(icosphere(0), path)
    before = path.read_bytes()

    def broken_write(self, data):  # half the bytes, then the disk "fills up"
        with open(self, "wb") as f:
            f.write(data[: len(data) // 2])
        raise OSError("No space left on device")

    monkeypatch.setattr(pathlib.Path, "write_bytes", broken_write)
    with pytest.raises(OSError, match="No space"):
        save_mesh(icosphere(2), path)
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert _files(tmp_path) == ["mesh.ply"]


# --------------------------------------------------------------------------- images


@pytest.mark.parametrize("channels", [1, 2, 3, 4])
@pytest.mark.parametrize("interlace", [False, True])
def test_load_image_keeps_16_bits(tmp_path, channels, interlace):
    rng = np.random.default_rng(channels)
    image = rng.integers(0, 65536, size=(23, 29, channels), dtype=np.uint16)
    image[0, 0] = [65535] * channels
    path = tmp_path / "deep.png"
    _write_png16(path, image, interlace=interlace)  # rows use all five filter types
    got = load_image(path)
    assert got.dtype == np.float32
    assert got.shape == (23, 29, 4 if channels in (2, 4) else 3)
    expected = image.astype(np.float64) / 65535
    if channels <= 2:  # grey (+ alpha) → RGB (+ alpha)
        expected = np.concatenate([expected[..., :1]] * 3 + [expected[..., 1:]], axis=-1)
    np.testing.assert_allclose(got, expected, atol=1e-7)
    assert len(np.unique(got)) > 256


def test_save_image_quantises_and_load_image_reads_8_bit(tmp_path):
    values = np.array([-0.5, 0.0, 0.5 / 255 - 1e-6, 0.5 / 255 + 1e-6, 0.5, 1.0, 7.0])
    image = np.broadcast_to(values[None, :, None], (2, 7, 3)).copy()
    path = tmp_path / "rgb.png"
    save_image(path, image)
    stored = np.asarray(Image.open(path))
    assert stored.dtype == np.uint8 and stored.shape == (2, 7, 3)
    np.testing.assert_array_equal(stored[0, :, 0], [0, 0, 0, 1, 128, 255, 255])
    np.testing.assert_array_equal(load_image(path), stored / np.float32(255))

    rgba = np.random.default_rng(1).uniform(size=(5, 6, 4))
    save_image(tmp_path / "rgba.png", rgba)
    got = load_image(tmp_path / "rgba.png")
    assert got.shape == (5, 6, 4)
    np.testing.assert_allclose(got, np.round(rgba * 255) / 255, atol=1e-6)
    # image row 0 is the top row of the file
    top = np.zeros((4, 4, 3))
    top[0] = 1.0
    save_image(tmp_path / "top.png", top)
    assert np.asarray(Image.open(tmp_path / "top.png"))[0].min() == 255


def test_load_image_grey_palette_jpeg(tmp_path):
    grey = np.arange(48, dtype=np.uint8).reshape(6, 8) * 5
    Image.fromarray(grey, mode="L").save(tmp_path / "grey.png")
    got = load_image(tmp_path / "grey.png")
    assert got.shape == (6, 8, 3)
    for c in range(3):
        np.testing.assert_array_equal(got[..., c], grey / np.float32(255))

    rgb = np.zeros((6, 8, 3), np.uint8)
    rgb[:, 4:] = [200, 30, 60]
    Image.fromarray(rgb).convert("P", palette=Image.Palette.ADAPTIVE).save(tmp_path / "pal.png")
    np.testing.assert_allclose(load_image(tmp_path / "pal.png"), rgb / 255, atol=1e-6)

    smooth = np.broadcast_to(np.linspace(0, 255, 32)[None, :, None], (16, 32, 3)).astype(np.uint8)
    Image.fromarray(smooth).save(tmp_path / "photo.jpg", quality=95)
    got = load_image(tmp_path / "photo.jpg")
    assert got.shape == (16, 32, 3) and np.abs(got - smooth / 255).max() < 0.05


def test_image_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothing.png"):
        load_image(tmp_path / "nothing.png")
    (tmp_path / "fake.png").write_bytes(b"not an image")
    with pytest.raises(ValueError, match="fake.png"):
        load_image(tmp_path / "fake.png")
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        save_image(tmp_path / "bad.png", np.zeros((4, 4, 2)))
    with pytest.raises(ValueError, match="non-finite"):
        save_image(tmp_path / "nan.png", np.full((2, 2, 3), np.nan))
    with pytest.raises(ValueError, match="unknown image format"):
        save_image(tmp_path / "image.nope", np.zeros((2, 2, 3)))
    assert _files(tmp_path) == ["fake.png"]


@pytest.mark.parametrize("cut", [0.3, 0.6, 0.9])
def test_truncated_16_bit_png_is_a_value_error(tmp_path, cut):
    """A cut-off 16-bit PNG gave a bare zlib.error traceback; now a ValueError naming it."""
    path = tmp_path / "deep.png"
    rng = np.random.default_rng(1)
    _write_png16(path, rng.integers(0, 65536, (16, 16, 3), dtype=np.uint16))
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * cut)])
    with pytest.raises(ValueError, match=r"load_image: '.*deep\.png' is (a corrupt or truncated "
                                         r"16-bit PNG|not a valid PNG)"):
        load_image(path)


def test_interrupted_write_leaves_no_temporary_file(tmp_path, monkeypatch):
    """KeyboardInterrupt (not an Exception) mid-write: no output, no hidden temporary file."""
    def interrupted(self, data):
        with open(self, "wb") as f:
            f.write(data[:10])
        raise KeyboardInterrupt

    monkeypatch.setattr(pathlib.Path, "write_bytes", interrupted)
    with pytest.raises(KeyboardInterrupt):
        save_image(tmp_path / "o.png", np.zeros((4, 4, 3)))
    monkeypatch.undo()
    assert _files(tmp_path) == []


def test_save_gif(tmp_path):
    frames = np.stack([np.full((8, 10, 3), t / 4) for t in range(5)])
    path = tmp_path / "movie.gif"
    save_gif(path, frames, fps=10)
    back = iio.imread(path, index=None)
    assert back.shape[:3] == (5, 8, 10)
    levels = np.round(frames.mean(axis=(1, 2, 3)) * 255)
    np.testing.assert_allclose(back[..., :3].mean(axis=(1, 2, 3)), levels, atol=2)
    assert iio.immeta(path, index=0)["duration"] == 100
    assert _files(tmp_path) == ["movie.gif"]


# --------------------------------------------------------------------------- real data


def test_real_16_bit_photo(shared_dir):
    path = shared_dir / "datasets" / "diligent_ball" / "images" / "001.png"
    image = load_image(path)
    assert image.shape == (182, 182, 3) and image.dtype == np.float32
    assert len(np.unique(image)) > 256
    # an independent decoder: Pillow reduces 16-bit RGB PNGs to their high byte
    pillow = np.asarray(Image.open(path))
    if pillow.dtype == np.uint8:
        high_byte = (np.round(image * 65535).astype(np.uint16) >> 8).astype(np.uint8)
        np.testing.assert_array_equal(high_byte, pillow)


def test_real_scanned_vertex_coloured_mesh(shared_dir):
    models = shared_dir / "datasets" / "lmo_scene2_subset" / "models"
    mesh = load_mesh(models / "obj_000001.ply")  # the ape: ASCII PLY, mm, normals + RGB
    assert (mesh.num_vertices, mesh.num_faces) == (5841, 11678)
    colors = np.asarray(mesh.colors)
    assert colors.min() >= 0 and colors.max() <= 1 and colors.std() > 0.01
    normals = np.asarray(mesh.normals)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-3)
    info = json.loads((models / "models_info.json").read_text())["1"]
    v = np.asarray(mesh.vertices)
    np.testing.assert_allclose(v.min(axis=0), [info["min_x"], info["min_y"], info["min_z"]],
                               atol=1e-2)  # units untouched (mm)
    np.testing.assert_allclose(v.max(axis=0) - v.min(axis=0),
                               [info["size_x"], info["size_y"], info["size_z"]], atol=1e-2)


@pytest.mark.parametrize("channels", [0, 3, 4])
def test_save_image_uint16_round_trip(tmp_path, channels):
    """uint16 → save_image (16-bit PNG via pypng) → load_image_levels: the same integers."""
    rng = np.random.default_rng(7)
    shape = (5, 6) if channels == 0 else (5, 6, channels)
    image = rng.integers(0, 65536, size=shape, dtype=np.uint16)
    image.flat[0] = 65535
    path = tmp_path / "deep.png"
    save_image(path, image)
    back = load_image_levels(path)
    assert back.dtype == np.uint16
    expected = np.repeat(image[..., None], 3, axis=-1) if channels == 0 else image
    np.testing.assert_array_equal(back, expected)
    assert np.iinfo(back.dtype).max == 65535 and back.max() == 65535
    with pytest.raises(ValueError, match=r"save_image: .*16-bit PNG; got '.*deep\.tif'"):
        save_image(tmp_path / "deep.tif", image)
    assert _files(tmp_path) == ["deep.png"]
