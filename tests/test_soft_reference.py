"""The soft renderer against SoftRas by brute force (`numpy_reference.soft_reference`: a loop
over every pixel and every face in float64, sharing no code with diffrast).

Two overlapping spheres of different colours at different depths (the depth softmax between
them matters), a non-square image (distances in units of the shorter side), every light type
and a specular highlight; σ and γ large enough that each pixel blends many pairs, inside and
outside their triangles, and the background.
"""

import jax.numpy as jnp
import numpy as np
import pytest

import diffrast as dr
from diffrast import transforms as tf
from helpers import dr_lights
from numpy_reference import soft_reference

W, H = 26, 20
SIGMA, GAMMA = 4e-3, 3e-2


LIGHTS = [{"type": "ambient", "color": (1.0, 1.0, 1.0), "intensity": 0.3},
          {"type": "point", "position": (1.5, 2.0, 2.5), "color": (1.0, 1.0, 1.0),
           "intensity": 0.9, "attenuation": (1.0, 0.05, 0.01)},
          {"type": "directional", "direction": (-0.3, 0.5, 0.8), "color": (1.0, 1.0, 1.0),
           "intensity": 0.4}]
MATERIAL = {"color": (0.7, 0.7, 0.7), "ka": 0.3, "kd": 0.6, "ks": 0.5, "shininess": 12.0,
            "specular": "phong"}


def _scene():
    a = dr.icosphere(1, radius=0.7, dtype=jnp.float64)
    b = dr.icosphere(1, radius=0.45, dtype=jnp.float64)
    b = dr.Mesh(vertices=b.vertices + jnp.array([0.55, 0.2, 0.6]), faces=b.faces)
    colors = np.r_[np.tile([0.8, 0.4, 0.2], (a.num_vertices, 1)),
                   np.tile([0.2, 0.5, 0.9], (b.num_vertices, 1))]
    colors[::7] = [0.3, 0.9, 0.3]  # vertex colours that vary inside faces
    merged = dr.merge_meshes([a, b])
    normals = np.r_[np.asarray(a.vertices) / 0.7,
                    (np.asarray(b.vertices) - [0.55, 0.2, 0.6]) / 0.45]
    mesh = dr.Mesh(vertices=merged.vertices, faces=merged.faces, normals=jnp.asarray(normals),
                   colors=jnp.asarray(colors))
    cam = dr.Camera.look_at(jnp.array([0.4, 0.3, 3.2]), jnp.array([0.1, 0.0, 0.0]),
                            fov_y=40.0, near=0.5, far=10.0, width=W, height=H)
    model = tf.translate(jnp.array([0.05, -0.1, 0.0])) @ tf.rotation_from_rotvec(
        jnp.array([0.2, -0.4, 0.1]))
    return dr.Scene(mesh, cam, dr_lights(LIGHTS), dr.Material(**MATERIAL), model)


@pytest.mark.parametrize("shading", ["flat", "gouraud", "phong"])
def test_soft_render_equals_softras_by_brute_force(shading):
    scene = _scene()
    settings = dr.RenderSettings(mode="soft", shading=shading, sigma=SIGMA, gamma=GAMMA,
                                 background=(0.1, 0.2, 0.3), capacity=16384)
    out = dr.render(scene, settings)
    ref = soft_reference(
        vertices=np.asarray(scene.mesh.vertices), faces=np.asarray(scene.mesh.faces),
        normals=np.asarray(scene.mesh.normals), colors=np.asarray(scene.mesh.colors),
        model=np.asarray(scene.model), view=np.asarray(scene.camera.view),
        projection=np.asarray(scene.camera.projection), near=0.5, far=10.0, width=W, height=H,
        lights=LIGHTS, material=MATERIAL,
        shading=shading, sigma=SIGMA, gamma=GAMMA, background=(0.1, 0.2, 0.3))
    rgb, alpha, depth, normal = ref
    # The scene is what the test claims: pixels that blend several pairs and the background.
    assert 0.2 < float(np.mean(alpha > 0.5)) < 0.8
    assert float(np.mean((alpha > 0.01) & (alpha < 0.99))) > 0.05
    for name, got, want in (("rgb", out.rgb, rgb), ("alpha", out.alpha, alpha),
                            ("depth", out.depth, depth), ("normal", out.normal, normal)):
        np.testing.assert_allclose(np.asarray(got), want, atol=1e-9, rtol=1e-9, err_msg=name)
