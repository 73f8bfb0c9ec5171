"""The scene-graph bicycle (`diffrast.bicycle`): print every world matrix, then render it.

The root "bike" node is translated by Td (the frame position); "wheel1" and "wheel2" turn by
the wheel angle about their own hubs, Td·T(+c)·R·T(−c); the "frame" rides with Td alone.

    python examples/bicycle_scene.py [--quick] [--angle RADIANS] [--position X Y Z] [--out PNG]

The rendering step runs only when `diffrast.render` is available.
"""

from __future__ import annotations

import argparse
import importlib.util
import pathlib

import numpy as np

from diffrast.compile_cache import enable_compile_cache
from diffrast.scene_graph import bicycle, flatten, world_matrices


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small image (fast smoke run)")
    parser.add_argument("--angle", type=float, default=0.6, help="wheel angle in radians")
    parser.add_argument("--position", type=float, nargs=3, default=(0.0, 0.0, 0.0),
                        metavar=("X", "Y", "Z"), help="frame position Td")
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("bicycle.png"),
                        help="output image (PNG)")
    parser.add_argument("--no-compile-cache", action="store_true",
                        help="do not use the persistent compilation cache")
    args = parser.parse_args(argv)
    if not args.no_compile_cache:
        enable_compile_cache()
    return args


def render_bike(root, out: pathlib.Path, width: int, height: int) -> None:
    """Render the flattened bike with a perspective camera and save it to `out`."""
    from diffrast.camera import Camera
    from diffrast.io import save_image
    from diffrast.render import RenderSettings, Scene, render
    from diffrast.shading import AmbientLight, DirectionalLight, Material, PointLight

    mesh = flatten(root)
    centre = np.asarray(world_matrices(root)["bike"])[:3, 3] + [0.0, 0.45, 0.0]
    camera = Camera.look_at(centre + [0.6, 0.5, 2.4], centre, (0.0, 1.0, 0.0), fov_y=38.0,
                            near=0.1, far=20.0, width=width, height=height)
    lights = (
        AmbientLight(intensity=0.35),
        DirectionalLight(direction=(0.4, 1.0, 0.7), intensity=0.8),
        PointLight(position=tuple(centre + [-1.5, 2.0, 2.0]), intensity=0.5),
    )
    scene = Scene(mesh, camera, lights, Material(ka=0.4, kd=0.8, ks=0.3, shininess=24.0))
    image = render(scene, RenderSettings(mode="hard", shading="phong",
                                         background=(0.92, 0.94, 0.97)))
    save_image(out, np.asarray(image.rgb))
    print(f"rendered {mesh.num_faces} triangles at {width}x{height} → {out}")


def main(argv=None) -> None:
    args = parse_args(argv)
    root = bicycle(args.angle, tuple(args.position))
    np.set_printoptions(precision=4, suppress=True)
    for name, matrix in world_matrices(root).items():
        print(f"{name}:\n{np.asarray(matrix)}\n")
    if importlib.util.find_spec("diffrast.render") is None:
        print("diffrast.render is not available: skipping the rendering")
        return
    width, height = (160, 120) if args.quick else (640, 480)
    render_bike(root, args.out, width, height)


if __name__ == "__main__":
    main()
