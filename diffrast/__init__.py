"""diffrast — a differentiable mesh renderer in JAX (OpenGL conventions, hard and soft z-buffer).

The data flow, one module per stage (read them in this order):

    scene        Scene, Mesh, cameras, lights, Material    render.py, mesh.py, camera.py,
                                                           shading.py, io.py, mesh_io.py
                 (several parts; padded mesh batches)      parts.py
    transforms   model → world → eye → clip (p' = M @ p)   transforms.py, rotations.py,
                                                           projections.py, matrix_stack.py,
                                                           scene_graph.py
    clipping     near plane in clip space (≤ 2 triangles)  clip.py, triangles.py
    setup        pixel boxes, fragment slots               raster.py, capacity.py
    visibility   z-buffer winners / soft candidates        visibility.py, coverage.py
    fragments    barycentrics, depth, edge distance (grad) fragments.py
    shading      flat / Gouraud / Phong, Blinn or Phong    surface.py, shading.py
    blend        hard z-buffer or SoftRas aggregation      blend.py
                 (or deferred: G-buffer once, light often)  deferred.py
    image        RenderOutput (rgb, alpha, depth, normal)  render.py
    (checks      traced values: raise, or NaN when cached  checks.py)
    (batches     over devices: shard_map, NamedSharding    sharding.py, docs/SCALING.md)
    loss, solver                                           the `fitting` package (above this one)

Conventions (docs/DESIGN.md): right-handed world, column vectors, camera looks down −z, NDC in
[−1, 1], glViewport with pixel centres at +0.5, images returned top row first.
"""

from . import _interrupt as interrupt
from . import transforms as transforms
from .camera import AbstractCamera as AbstractCamera
from .camera import Camera as Camera
from .camera import OpenCVCamera as OpenCVCamera
from .camera import OrthographicCamera as OrthographicCamera
from .camera import PerspectiveCamera as PerspectiveCamera
from .camera import project as project
from .checks import traced_checks as traced_checks
from .clip import clip_near as clip_near
from .compile_cache import enable_compile_cache as enable_compile_cache
from .deferred import GBuffer as GBuffer
from .deferred import gbuffer as gbuffer
from .deferred import shade as shade
from .fragments import Fragments as Fragments
from .fragments import interpolate as interpolate
from .io import atomic_path as atomic_path
from .io import load_image as load_image
from .io import load_image_levels as load_image_levels
from .io import load_mesh as load_mesh
from .io import save_gif as save_gif
from .io import save_image as save_image
from .io import save_mesh as save_mesh
from .io import to_uint8 as to_uint8
from .matrix_stack import MatrixStack as MatrixStack
from .mesh import Mesh as Mesh
from .mesh import face_areas as face_areas
from .mesh import face_normals as face_normals
from .mesh import merge_meshes as merge_meshes
from .mesh import transform_mesh as transform_mesh
from .mesh import vertex_normals as vertex_normals
from .parts import pad_meshes as pad_meshes
from .parts import stack_materials as stack_materials
from .primitives import cube as cube
from .primitives import default_object as default_object
from .primitives import icosphere as icosphere
from .primitives import torus as torus
from .render import RenderOutput as RenderOutput
from .render import RenderSettings as RenderSettings
from .render import Scene as Scene
from .render import plan_capacity as plan_capacity
from .render import render as render
from .scene_graph import Node as Node
from .scene_graph import NodeTransform as NodeTransform
from .scene_graph import bicycle as bicycle
from .scene_graph import flatten as flatten
from .scene_graph import world_matrices as world_matrices
from .shading import AmbientLight as AmbientLight
from .shading import DirectionalLight as DirectionalLight
from .shading import Material as Material
from .shading import PointLight as PointLight
from .shading import illuminate as illuminate
from .shading import sample_texture as sample_texture
from .sharding import batch_mesh as batch_mesh
from .sharding import plan_batch_capacity as plan_batch_capacity
from .sharding import shard_batch as shard_batch
from .sharding import sharded_map as sharded_map

__version__ = "0.1.0"

__all__ = [
    "AbstractCamera", "AmbientLight", "Camera", "DirectionalLight", "Fragments", "GBuffer",
    "Material",
    "MatrixStack", "Mesh", "Node", "NodeTransform", "OpenCVCamera", "OrthographicCamera",
    "PerspectiveCamera", "PointLight", "RenderOutput", "RenderSettings", "Scene",
    "atomic_path", "batch_mesh", "bicycle", "clip_near", "cube", "default_object",
    "enable_compile_cache", "face_areas",
    "face_normals", "flatten", "icosphere", "illuminate", "interpolate", "interrupt",
    "load_image", "load_image_levels", "load_mesh", "merge_meshes", "pad_meshes",
    "plan_batch_capacity", "plan_capacity", "project", "render", "sample_texture", "shade",
    "save_gif", "save_image", "save_mesh", "shard_batch", "sharded_map", "stack_materials",
    "to_uint8", "torus",
    "traced_checks", "transform_mesh", "transforms", "vertex_normals", "world_matrices",
]
