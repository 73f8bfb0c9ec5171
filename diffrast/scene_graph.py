"""A scene graph of transform nodes, and a bicycle built with it.

A `Node` carries a local `NodeTransform`, an optional mesh (in the node's own coordinates)
and child nodes. A node's world matrix is its parent's world matrix times its local matrix,
`W_child = W_parent @ M_local`: exactly what glPushMatrix / glMultMatrix / glPopMatrix build
while walking the tree (see `diffrast.matrix_stack`). Everything is an equinox Module, so a
whole graph is a pytree whose float parameters are leaves: world matrices and the flattened
mesh are differentiable in every translation, rotation, scale and pivot.

Meshes come from `diffrast.mesh` / `diffrast.primitives`, imported inside the functions that
need them, so building and evaluating transform-only graphs needs neither module.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from . import transforms
from ._args import _float_dtype
from ._typing import Mat4Like, Scalar, Vec3Like

if TYPE_CHECKING:
    from .mesh import Mesh
    from .shading import Material

__all__ = ["NodeTransform", "Node", "world_matrices", "flatten", "bicycle"]


class NodeTransform(eqx.Module):
    """A node's local transform: scale and rotation about a pivot, then a translation.

    `matrix() = T(translation) · T(pivot) · R(rotation) · S(scale) · T(−pivot)`, where
    `rotation` is a rotation vector (axis · angle in radians, see
    `transforms.rotation_from_rotvec`). The pivot stays fixed under the rotation and scale,
    which turns a wheel about its own centre: `T(+c) · R · T(−c)`.

    All four fields are `[3]` arrays of one floating dtype (that of the array arguments, else
    the default float); `scale` may be given as a scalar.
    """

    translation: Float[Array, "3"]
    rotation: Float[Array, "3"]
    scale: Float[Array, "3"]
    pivot: Float[Array, "3"]

    def __init__(
        self,
        translation: Vec3Like = (0.0, 0.0, 0.0),
        rotation: Vec3Like = (0.0, 0.0, 0.0),
        scale: Vec3Like | Scalar = (1.0, 1.0, 1.0),
        pivot: Vec3Like = (0.0, 0.0, 0.0),
    ):
        dtype = _float_dtype(translation, rotation, scale, pivot)
        scale = jnp.asarray(scale, dtype)
        if scale.shape == ():
            scale = jnp.broadcast_to(scale, (3,))
        for name, value in (
            ("translation", translation),
            ("rotation", rotation),
            ("scale", scale),
            ("pivot", pivot),
        ):
            value = jnp.asarray(value, dtype)
            if value.shape != (3,):
                raise ValueError(
                    f"NodeTransform: `{name}` must have shape (3,), got {value.shape}"
                )
            setattr(self, name, value)

    def matrix(self) -> Float[Array, "4 4"]:
        """The local `[4, 4]` matrix `T(translation)·T(pivot)·R·S·T(−pivot)`."""
        return _local_matrix(self.translation, self.rotation, self.scale, self.pivot)


@jax.jit
def _local_matrix(translation, rotation, scale, pivot) -> Float[Array, "4 4"]:
    return transforms.compose(
        transforms.translate(translation),
        transforms.translate(pivot),
        transforms.rotation_from_rotvec(rotation),
        transforms.scale(scale),
        transforms.translate(-pivot),
    )


class Node(eqx.Module):
    """A scene-graph node: a `name` (static, unique in its tree), a local `transform`, an
    optional `mesh` (a `diffrast.mesh.Mesh` in the node's local coordinates), `children`
    and an optional `material` (a `diffrast.Material`, used by `Scene.from_graph`, where
    every node with a mesh becomes a part with its own matrix and material)."""

    name: str = eqx.field(static=True)
    transform: NodeTransform
    mesh: Mesh | None
    children: tuple[Node, ...]
    material: Material | None

    def __init__(
        self,
        name: str,
        transform: NodeTransform | None = None,
        mesh=None,
        children: Sequence[Node] = (),
        material=None,
    ):
        if not isinstance(name, str) or not name:
            raise ValueError(f"Node: `name` must be a non-empty str, got {name!r}")
        if transform is None:
            transform = NodeTransform()
        if not isinstance(transform, NodeTransform):
            raise TypeError(
                f"Node({name!r}): `transform` must be a NodeTransform, got {transform!r}"
            )
        if mesh is not None and not (hasattr(mesh, "vertices") and hasattr(mesh, "faces")):
            raise TypeError(f"Node({name!r}): `mesh` must be a diffrast.mesh.Mesh or None")
        children = tuple(children)
        for i, child in enumerate(children):
            if not isinstance(child, Node):
                raise TypeError(f"Node({name!r}): `children[{i}]` must be a Node, got {child!r}")
        from .shading import Material

        if material is not None and not isinstance(material, Material):
            raise TypeError(f"Node({name!r}): `material` must be a diffrast.Material or None, "
                            f"got {type(material).__name__}")
        self.name = name
        self.transform = transform
        self.mesh = mesh
        self.children = children
        self.material = material


def _walk(root: Node, parent: Mat4Like | None):
    """Yield `(node, world_matrix)` depth-first (parents before children); names must be unique."""
    if not isinstance(root, Node):
        raise TypeError(f"scene graph: `root` must be a Node, got {type(root).__name__}")
    if parent is None:
        parent = transforms.identity(root.transform.translation.dtype)
    parent = jnp.asarray(parent, _float_dtype(parent, root.transform.translation))
    if parent.shape != (4, 4):
        raise ValueError(f"scene graph: `parent` must have shape (4, 4), got {parent.shape}")
    seen: set[str] = set()
    pending = [(root, parent)]
    while pending:
        node, parent_matrix = pending.pop()
        if node.name in seen:
            raise ValueError(f"scene graph: node name {node.name!r} is used more than once")
        seen.add(node.name)
        world = parent_matrix @ node.transform.matrix()
        yield node, world
        pending.extend((child, world) for child in reversed(node.children))


def world_matrices(
    root: Node, parent: Mat4Like | None = None
) -> dict[str, Float[Array, "4 4"]]:
    """Every node's world matrix `parent · M_root · … · M_node`, keyed by node name.

    `parent` (default identity) is the matrix the root hangs from. Order: depth-first,
    parents before children, children in order (the order glPushMatrix/glPopMatrix visit them).
    """
    return {node.name: world for node, world in _walk(root, parent)}


def flatten(root: Node, parent: Mat4Like | None = None) -> Mesh:
    """All meshes of the tree in world space, merged into one `diffrast.mesh.Mesh`.

    Each node's mesh goes through `transform_mesh` with its world matrix (normals by the
    normal matrix), then `merge_meshes` concatenates them in `world_matrices` order.
    """
    from .mesh import merge_meshes, transform_mesh

    meshes = [
        transform_mesh(node.mesh, world)
        for node, world in _walk(root, parent)
        if node.mesh is not None
    ]
    if not meshes:
        raise ValueError(f"flatten: no node under {root.name!r} has a mesh")
    return merge_meshes(meshes)


# --------------------------------------------------------------------------------------------
# The bicycle
# --------------------------------------------------------------------------------------------


def _colored(mesh, color):
    """`mesh` with every vertex coloured `color` (`[3]`)."""
    colors = jnp.broadcast_to(jnp.asarray(color, mesh.vertices.dtype), mesh.vertices.shape)
    return dataclasses.replace(mesh, colors=colors)


def _bar(start, end, thickness: float, dtype):
    """A box of square cross-section `thickness` from `start` to `end` (points in the xy plane)."""
    from .mesh import transform_mesh
    from .primitives import cube

    (x0, y0), (x1, y1) = start, end
    length = math.hypot(x1 - x0, y1 - y0)
    M = transforms.trs(
        ((x0 + x1) / 2, (y0 + y1) / 2, 0.0),
        transforms.rotate_z(math.atan2(y1 - y0, x1 - x0)),
        (length + thickness, thickness, thickness),
    )
    return transform_mesh(cube(1.0, dtype=dtype), M.astype(dtype))


def _wheel_mesh(radius: float, tube: float, dtype):
    """A wheel centred at the origin, axle along z: a torus tyre and two crossed spokes."""
    from .mesh import merge_meshes
    from .primitives import torus

    tyre = _colored(torus(radius, tube, 48, 12, dtype=dtype), (0.12, 0.12, 0.12))
    spokes = []
    for a in (0.0, math.pi / 2):
        rim = (radius * math.cos(a), radius * math.sin(a))
        spoke = _bar((-rim[0], -rim[1]), rim, tube / 2, dtype)
        spokes.append(_colored(spoke, (0.75, 0.75, 0.75)))
    return merge_meshes([tyre, *spokes])


def _frame_mesh(radius: float, base: float, tube: float, dtype):
    """A diamond frame in bike coordinates (hubs at `(∓base/2, radius)`), with saddle and bars."""
    from .mesh import merge_meshes

    rear, front = (-base / 2, radius), (base / 2, radius)
    bracket = (-0.1 * base, radius)
    seat = (-0.2 * base, 1.9 * radius)
    head = (0.38 * base, 1.9 * radius)
    tubes = [
        (rear, bracket),  # chain stay
        (rear, seat),  # seat stay
        (bracket, seat),  # seat tube
        (seat, head),  # top tube
        (bracket, head),  # down tube
        (head, front),  # fork
    ]
    parts = [_colored(_bar(a, b, tube, dtype), (0.8, 0.1, 0.1)) for a, b in tubes]
    saddle_y = seat[1] + 1.5 * tube
    saddle = (seat[0] - 0.06 * base, saddle_y), (seat[0] + 0.06 * base, saddle_y)
    stem = head, (head[0] - 0.05 * base, head[1] + 0.25 * radius)
    parts.append(_colored(_bar(*saddle, 2 * tube, dtype), (0.1, 0.1, 0.1)))
    parts.append(_colored(_bar(*stem, tube, dtype), (0.6, 0.6, 0.6)))
    return merge_meshes(parts)


def bicycle(
    wheel_angle: Scalar = 0.0,
    frame_position: Vec3Like = (0.0, 0.0, 0.0),
    *,
    wheel_radius: float = 0.35,
    wheel_base: float = 1.05,
    tube_radius: float = 0.03,
    wheel_mesh=None,
    frame_mesh=None,
) -> Node:
    """The scene-graph bike: the frame and two wheels under one translated root.

    Bike coordinates: ground at `y = 0`, riding along +x, wheels in the xy plane with the
    axle along z. The rear wheel's centre is `c1 = (−wheel_base/2, wheel_radius, 0)`, the
    front one's `c2 = (+wheel_base/2, wheel_radius, 0)`. The tree is

        "bike"    translation = frame_position                  → world Td
        ├ "wheel1" rotation (0, 0, wheel_angle) about pivot c1  → Td·T(+c1)·R_z(angle)·T(−c1)
        ├ "wheel2" rotation (0, 0, wheel_angle) about pivot c2  → Td·T(+c2)·R_z(angle)·T(−c2)
        └ "frame"  identity                                     → Td

    which is the matrix-stack sequence push/translate/rotate/translate/render/pop. A positive
    angle turns the wheels counter-clockwise seen from +z (rolling towards −x).
    `wheel_angle` and `frame_position` may be traced (differentiable); the geometry sizes are
    Python floats. `wheel_mesh` (a wheel centred at the origin, axle along z; default a torus
    tyre with two spokes) is placed at both centres; `frame_mesh` (default: thin boxes) is
    given in bike coordinates.
    """
    from .mesh import transform_mesh

    dtype = _float_dtype(wheel_angle, frame_position)
    if wheel_mesh is None:
        wheel_mesh = _wheel_mesh(wheel_radius, tube_radius, dtype)
    if frame_mesh is None:
        frame_mesh = _frame_mesh(wheel_radius, wheel_base, tube_radius, dtype)
    angle = jnp.asarray(wheel_angle, dtype)
    if angle.shape != ():
        raise ValueError(f"bicycle: `wheel_angle` must be a scalar, got shape {angle.shape}")
    position = jnp.asarray(frame_position, dtype)
    if position.shape != (3,):
        raise ValueError(f"bicycle: `frame_position` must have shape (3,), got {position.shape}")
    spin = jnp.stack([jnp.zeros((), dtype), jnp.zeros((), dtype), angle])

    def wheel(name: str, centre: tuple[float, float, float]) -> Node:
        placed = transform_mesh(wheel_mesh, transforms.translate(jnp.asarray(centre, dtype)))
        return Node(name, NodeTransform(rotation=spin, pivot=jnp.asarray(centre, dtype)), placed)

    return Node(
        "bike",
        NodeTransform(translation=position),
        None,
        (
            wheel("wheel1", (-wheel_base / 2, wheel_radius, 0.0)),
            wheel("wheel2", (wheel_base / 2, wheel_radius, 0.0)),
            Node("frame", NodeTransform(translation=jnp.zeros(3, dtype)), frame_mesh),
        ),
    )
