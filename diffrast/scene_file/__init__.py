"""Scene files: a strict TOML schema for a diffrast scene and its render settings.

A scene file has six tables. Only `[mesh]` is required; every other table and key may be
omitted and then takes the default given here. Any unknown table or key, a wrong type, a wrong
length or an out-of-range value raises `SceneFileError` whose message starts with the full
key, e.g. `light[1].position: expected 3 numbers, got 2` (`[[light]]` entries are counted from
0, in file order).

```toml
[mesh]                        # required; exactly one of path / builtin
path = "model.obj"            # any format trimesh reads, relative to the TOML file
builtin = "icosphere"         # "icosphere" | "cube" | "torus" | "default"
subdivisions = 3              # builtin = "icosphere" only; integer in [0, 7]; default 3
color = [0.8, 0.8, 0.8]       # optional, in [0, 1]: sets every vertex colour (and drops any
                              # texture); default: the mesh's own vertex colours

[transform]                   # model matrix T·R·S; defaults give the identity
scale = [1.0, 1.0, 1.0]       # non-zero components
rotation = [0.0, 1.0, 0.0, 0.0]   # axis x, y, z (non-zero) and angle in degrees
translation = [0.0, 0.0, 0.0]

[camera]
eye = [0.0, 0.0, 3.0]         # must differ from target
target = [0.0, 0.0, 0.0]
up = [0.0, 1.0, 0.0]          # non-zero
projection = "perspective"    # "perspective" | "orthographic"
fov_y = 45.0                  # degrees, in (0, 180); perspective only
ortho_height = 2.0            # world units spanned by the image height, > 0; orthographic only
near = 0.1                    # > 0
far = 100.0                   # > near
width = 256                   # integer in [1, 16384]
height = 256                  # integer in [1, 16384]

[[light]]                     # zero or more; omitted: the two lights below
type = "ambient"              # required: "ambient" | "point" | "directional"
color = [1.0, 1.0, 1.0]       # in [0, 1]; default [1, 1, 1]
intensity = 0.2               # >= 0; default 1.0

[[light]]
type = "point"
position = [2.0, 2.0, 2.0]    # required for point lights (only)
color = [1.0, 1.0, 1.0]
intensity = 1.0
attenuation = [1.0, 0.0, 0.0] # point only: constant, linear, quadratic; >= 0, not all 0

# a directional light has direction = [x, y, z] (required, non-zero, towards the light)
# instead of position and attenuation.

[material]
color = [0.7, 0.5, 0.3]       # C_obj where the mesh has no vertex colours; in [0, 1]
ka = 0.1                      # >= 0
kd = 0.7                      # >= 0
ks = 0.4                      # >= 0
shininess = 32.0              # > 0
specular = "blinn"            # "blinn" | "phong"

[render]
mode = "hard"                 # "hard" | "soft"
shading = "phong"             # "flat" | "gouraud" | "phong"
sigma = 1e-4                  # > 0 (soft mode)
gamma = 1e-4                  # > 0 (soft mode)
background = [0.0, 0.0, 0.0]  # in [0, 1]
cull_backfaces = true
```

Numbers may be written as TOML integers or floats (`1` and `1.0` are the same); booleans
are never numbers, and NaN or infinite values are rejected. `width`, `height` and
`subdivisions` must be integers.

Public API: `SceneSpec` (the validated values, JSON-able through `to_dict()`),
`load_scene_file`, `parse_scene`, `build_scene` (cameras:
`build_camera`), `dump_scene_file`,
`default_scene`, `with_overrides` and `parse_size`.

The package: `_schema` (the value types, names and keys), `_parse` (validation),
`_build` (diffrast objects), `_write` (TOML through tomli-w).
"""

from ._build import build_camera as build_camera
from ._build import build_scene as build_scene
from ._parse import load_scene_file as load_scene_file
from ._parse import parse_scene as parse_scene
from ._parse import parse_size as parse_size
from ._parse import with_overrides as with_overrides
from ._schema import BUILTINS as BUILTINS
from ._schema import CAMERA_KEYS as CAMERA_KEYS
from ._schema import DEFAULT_LIGHTS as DEFAULT_LIGHTS
from ._schema import LIGHT_KEYS as LIGHT_KEYS
from ._schema import LIGHT_TYPES as LIGHT_TYPES
from ._schema import MATERIAL_KEYS as MATERIAL_KEYS
from ._schema import MAX_IMAGE_SIZE as MAX_IMAGE_SIZE
from ._schema import MAX_SUBDIVISIONS as MAX_SUBDIVISIONS
from ._schema import MESH_KEYS as MESH_KEYS
from ._schema import MODES as MODES
from ._schema import PROJECTIONS as PROJECTIONS
from ._schema import RENDER_KEYS as RENDER_KEYS
from ._schema import SHADINGS as SHADINGS
from ._schema import SPECULARS as SPECULARS
from ._schema import TOP_LEVEL_KEYS as TOP_LEVEL_KEYS
from ._schema import TRANSFORM_KEYS as TRANSFORM_KEYS
from ._schema import CameraSpec as CameraSpec
from ._schema import LightSpec as LightSpec
from ._schema import MaterialSpec as MaterialSpec
from ._schema import MeshSpec as MeshSpec
from ._schema import RenderSpec as RenderSpec
from ._schema import SceneFileError as SceneFileError
from ._schema import SceneSpec as SceneSpec
from ._schema import TransformSpec as TransformSpec
from ._schema import Vec3 as Vec3
from ._schema import default_scene as default_scene
from ._write import dump_scene_file as dump_scene_file
from ._write import scene_to_toml as scene_to_toml

__all__ = [
    "SceneFileError",
    "MeshSpec",
    "TransformSpec",
    "CameraSpec",
    "LightSpec",
    "MaterialSpec",
    "RenderSpec",
    "SceneSpec",
    "BUILTINS",
    "load_scene_file",
    "parse_scene",
    "build_camera",
    "build_scene",
    "dump_scene_file",
    "scene_to_toml",
    "default_scene",
    "with_overrides",
    "parse_size",
]
