"""The simulator's visible world, built from a world.yaml (`WorldConfig`).

The world is a list of textured planes in local NED (metres, origin at home),
the one scene description both camera renderers draw:

- the ground, an infinite plane tiled with a seeded texture, 1 mm below
  NED z = 0 so markers lying on it never fight with it for depth;
- each marker as a printed sheet (marker plus white quiet zone), lying on the
  ground or on the top face of its box (``on_box_m``: box height; the top is
  as wide as the sheet, or the box if that is larger), plus the box's 4 sides;
- each distractor box as its top face and 4 sides.

Plane frames follow sim.render_fast.TexturedPlane (x along texture columns,
y toward the texture's top row, z out of the visible side). A marker's plane
frame is the marker frame, so :func:`T_ned_marker` is exactly the pose the
detector should recover.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from markercli import frames
from sim.config import Distractor, WorldConfig, WorldMarker
from sim import textures
from sim.render_fast import TexturedPlane

#: ground plane depth below NED z = 0 (m): keeps markers on the ground in front of it
GROUND_DEPTH_M = 0.001
_UP_NED = np.array([0.0, 0.0, -1.0])
#: horizontal direction the light comes from (for the flat shading of box sides), NED
_SUN_NED = np.array([-0.6, 0.8, 0.0])


@dataclass
class Scene:
    """Planes in NED with a name each ("ground", "marker 7", "marker 7 box +x", ...)."""

    planes: list[TexturedPlane] = field(default_factory=list)
    names: list[str] = field(default_factory=list)

    def add(self, name: str, plane: TexturedPlane) -> None:
        self.planes.append(plane)
        self.names.append(name)

    def extend(self, other: Scene) -> None:
        self.planes.extend(other.planes)
        self.names.extend(other.names)


def T_ned_marker(m: WorldMarker) -> np.ndarray:
    """(4, 4) pose of a world marker (marker frame -> NED): flat, face up,
    +X toward `yaw_deg` clockwise from north, on top of its box if any."""
    R = frames.R_ned_marker_flat(math.radians(m.yaw_deg))
    return frames.T_from_R_t(R, [m.north_m, m.east_m, -m.on_box_m])


def marker_corners_ned(m: WorldMarker) -> np.ndarray:
    """(4, 3) NED corners of a world marker in OpenCV's corner order."""
    T = T_ned_marker(m)
    return frames.marker_object_points(m.size_m) @ T[:3, :3].T + T[:3, 3]


def _side_shade(normal_ned: np.ndarray) -> float:
    return 0.6 + 0.3 * max(0.0, float(normal_ned @ _SUN_NED))


def box_planes(name: str, north_m: float, east_m: float, yaw_rad: float, size_m: tuple[float, float, float],
               side_texture: np.ndarray, top_texture: np.ndarray | None) -> Scene:
    """The visible faces of a box standing on the ground.

    Box axes: x toward `yaw_rad` clockwise from north, y to its right, z down;
    `size_m` = (x length, y width, height). The top face is drawn with
    `top_texture` (texture top row toward the box's -y, like a marker of yaw
    `yaw_rad`) unless it is None; the 4 sides with `side_texture`, image top up.
    """
    lx, ly, h = (float(s) for s in size_m)
    R_ned_box = frames.rot_z(yaw_rad)
    centre = np.array([north_m, east_m, 0.0])
    scene = Scene()
    for axis, sign, width in ((0, 1, ly), (0, -1, ly), (1, 1, lx), (1, -1, lx)):
        n = sign * R_ned_box[:, axis]
        x = np.cross(_UP_NED, n)
        R = np.column_stack([x, _UP_NED, n])
        half = (lx if axis == 0 else ly) / 2.0
        origin = centre + n * half + _UP_NED * (h / 2.0)
        label = f"{'+' if sign > 0 else '-'}{'xy'[axis]}"
        scene.add(f"{name} {label}", TexturedPlane(side_texture, frames.T_from_R_t(R, origin), (width, h),
                                                   shade=_side_shade(n)))
    if top_texture is not None:
        R_top = frames.R_ned_marker_flat(yaw_rad)
        scene.add(f"{name} top", TexturedPlane(top_texture, frames.T_from_R_t(R_top, centre + _UP_NED * h), (lx, ly)))
    return scene


def marker_planes(m: WorldMarker, seed: int) -> Scene:
    """The printed marker (and its box if `on_box_m` > 0)."""
    scene = Scene()
    sheet, sheet_m = textures.marker_sheet(m.dictionary, m.id, m.size_m,
                                           sheet_m=m.on_box_m if m.on_box_m > 0 else None)
    scene.add(f"marker {m.id}", TexturedPlane(sheet, T_ned_marker(m), (sheet_m, sheet_m)))
    if m.on_box_m > 0:
        side = textures.box_texture((0.75, 0.7, 0.6), seed)
        scene.extend(box_planes(f"marker {m.id} box", m.north_m, m.east_m, math.radians(m.yaw_deg),
                                (sheet_m, sheet_m, m.on_box_m), side, None))
    return scene


def distractor_planes(d: Distractor, index: int, seed: int) -> Scene:
    tex = textures.box_texture(d.color_rgb, seed + 1000 * (index + 1))
    return box_planes(f"distractor {index}", d.north_m, d.east_m, math.radians(d.yaw_deg),
                      tuple(d.size_m), tex, tex)


def ground_plane(world: WorldConfig) -> TexturedPlane:
    g = textures.ground_texture(world.ground_texture, world.seed)
    T = frames.T_from_R_t(frames.R_ned_marker_flat(0.0), [0.0, 0.0, GROUND_DEPTH_M])
    return TexturedPlane(g.image, T, tile_m=g.tile_m)


def build_scene(world: WorldConfig) -> Scene:
    """Every plane of `world`: ground, markers (with boxes), distractors."""
    scene = Scene()
    scene.add("ground", ground_plane(world))
    for m in world.markers:
        scene.extend(marker_planes(m, world.seed))
    for i, d in enumerate(world.distractors):
        scene.extend(distractor_planes(d, i, world.seed))
    return scene
