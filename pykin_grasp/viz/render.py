"""A small CPU rasteriser for pictures and videos of a motion, headless: numpy, no GPU, no
display, no browser.

Triangles are projected by a pinhole camera, covered pixel by pixel inside each one's bounding
box (all triangles of a frame at once, vectorised), resolved by a z-buffer on perspective-correct
depth and lit by a two-sided lambert term (per vertex and interpolated for the body, per face
for the rest), the ground cast per pixel onto z = 0: the look of the HTML viewer.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from pykin_grasp.viz.meshes import MotionMeshes

__all__ = ["Camera", "Canvas", "camera_for", "rasterise", "MotionRenderer", "BACKGROUND", "BODY_COLOR"]

BACKGROUND = (0.957, 0.957, 0.949)
BODY_COLOR = (0.55, 0.68, 0.86)
OBJECT_COLOR = (0.93, 0.55, 0.25)
TABLE_COLOR = (0.62, 0.48, 0.36)
GROUND_COLORS = ((0.86, 0.86, 0.84), (0.80, 0.80, 0.78))
_NEAR = 0.05


@dataclass(frozen=True)
class Camera:
    """A pinhole camera looking from ``eye`` at ``target`` with +Z up.

    Attributes:
        eye: (3,) float64 position, metres. target: (3,) float64 the point at the image centre.
        fov_y: vertical field of view, radians. size: (width, height) in pixels.
    """

    eye: np.ndarray
    target: np.ndarray
    fov_y: float
    size: tuple[int, int]

    def axes(self) -> np.ndarray:
        """(3, 3) rows: the camera's right, up and backward (away from the target) unit vectors."""
        back = self.eye - self.target
        back = back / np.linalg.norm(back)
        right = np.cross([0.0, 0.0, 1.0], back)
        right = right / max(np.linalg.norm(right), 1e-12)
        return np.stack([right, np.cross(back, right), back])

    def project(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) pixel x, pixel y (down) and depth (metres in front of the camera) of world
        ``points: (N, 3)``."""
        width, height = self.size
        local = (np.asarray(points, np.float64) - self.eye) @ self.axes().T
        depth = -local[:, 2]
        focal = 0.5 * height / np.tan(self.fov_y / 2)
        safe = np.where(depth > 1e-9, depth, 1e-9)
        return np.stack([width / 2 + focal * local[:, 0] / safe, height / 2 - focal * local[:, 1] / safe, depth], axis=1)


def camera_for(bounds: np.ndarray, size=(640, 480), yaw: float = -1.1, pitch: float = 0.35) -> Camera:
    """The camera the HTML viewer opens with: orbiting the centre of ``bounds: (2, 3)`` at
    azimuth ``yaw`` and elevation ``pitch`` (radians), far enough to see all of it."""
    bounds = np.asarray(bounds, np.float64)
    if bounds.shape != (2, 3):
        raise ValueError(f"bounds must be (2, 3) (lowest, highest corner), got shape {bounds.shape}")
    target = bounds.mean(0)
    distance = 1.3 * max(float((bounds[1] - bounds[0]).max()), 1.5) + 1.0
    # Step back for images narrower than 4:3, so the scene's width still fits.
    distance *= max(1.0, (4 / 3) / (size[0] / size[1]))
    direction = np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)])
    return Camera(eye=target + distance * direction, target=target, fov_y=np.pi / 4, size=(int(size[0]), int(size[1])))


class Canvas:
    """An image being drawn: colour and z-buffer, filled by :meth:`draw`.

    Attributes:
        camera: the view; its size gives the image's.
        color: (height * width, 3) float64 RGB in [0, 1].
        inverse_depth: (height * width,) float64 1 / depth of the nearest surface drawn, 0 where none.
    """

    def __init__(self, camera: Camera, background=BACKGROUND):
        width, height = camera.size
        self.camera = camera
        self.color = np.empty((height * width, 3))
        self.color[:] = background
        self.inverse_depth = np.zeros(height * width)

    def copy(self) -> "Canvas":
        other = Canvas.__new__(Canvas)
        other.camera, other.color, other.inverse_depth = self.camera, self.color.copy(), self.inverse_depth.copy()
        return other

    def image(self) -> np.ndarray:
        """(height, width, 3) uint8."""
        width, height = self.camera.size
        return (self.color.reshape(height, width, 3) * 255).round().astype(np.uint8)

    def draw(
        self,
        vertices: np.ndarray,
        faces: np.ndarray,
        colors: np.ndarray,
        lit: np.ndarray | None = None,
        smooth: bool = False,
        cull: bool = False,
    ) -> "Canvas":
        """Draw triangles over what is there, nearer surfaces in front.

        Args:
            vertices: (N, 3) world positions, metres. faces: (F, 3) int indices into them.
            colors: (F, 3) float RGB in [0, 1] per face.
            lit: (F,) bool, False for faces drawn in their flat colour; default all lit.
            smooth: light interpolated from vertex normals (Gouraud; for the body), else per face.
            cull: skip the triangles that face away from the camera; only for a closed mesh
                wound outward (counter-clockwise seen from outside), which then looks the same.
        Returns:
            self.
        """
        camera = self.camera
        width, height = camera.size
        vertices = np.asarray(vertices, np.float64)
        faces = np.asarray(faces, np.int64)
        if len(faces) == 0:
            return self
        screen = camera.project(vertices)[faces]  # (F, 3 corners, x y depth)
        xs, ys, depth = screen[..., 0], screen[..., 1], screen[..., 2]
        area = (xs[:, 1] - xs[:, 0]) * (ys[:, 2] - ys[:, 0]) - (xs[:, 2] - xs[:, 0]) * (ys[:, 1] - ys[:, 0])
        x0 = np.clip(np.ceil(xs.min(1) - 0.5), 0, width).astype(np.int64)
        x1 = np.clip(np.floor(xs.max(1) - 0.5), -1, width - 1).astype(np.int64)
        y0 = np.clip(np.ceil(ys.min(1) - 0.5), 0, height).astype(np.int64)
        y1 = np.clip(np.floor(ys.max(1) - 0.5), -1, height - 1).astype(np.int64)
        # Triangles reaching behind the near plane are dropped (the scene is framed in front of
        # the camera; only far ground tiles behind it meet this), as are those covering no pixel centre.
        # Seen from outside, an outward counter-clockwise triangle turns clockwise on screen
        # (y points down): negative area. On a closed mesh the others are hidden behind these.
        facing = area < -1e-12 if cull else np.abs(area) > 1e-12
        keep = np.flatnonzero((depth.min(1) > _NEAR) & facing & (x1 >= x0) & (y1 >= y0))
        box_w = x1[keep] - x0[keep] + 1
        counts = box_w * (y1[keep] - y0[keep] + 1)
        total = int(counts.sum())
        if total == 0:
            return self
        # One candidate per (triangle, pixel of its bounding box), all triangles at once.
        owner = np.repeat(np.arange(len(keep)), counts)
        offset = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
        face = keep[owner]
        px = x0[face] + offset % box_w[owner]
        py = y0[face] + offset // box_w[owner]
        # Barycentric weights (edge functions over the signed area, so both windings) and
        # 1/depth (linear in screen space: perspective-correct) are affine in the pixel centre:
        # one (3, 3) row of coefficients per triangle, gathered once per candidate.
        coefficients = _screen_affine(xs[keep], ys[keep], depth[keep])[owner]  # (n, 3 [w0, w1, 1/depth], 3 [x, y, 1])
        cx, cy = px + 0.5, py + 0.5
        values = coefficients[:, :, 0] * cx[:, None] + coefficients[:, :, 1] * cy[:, None] + coefficients[:, :, 2]
        w0, w1, inverse = values[:, 0], values[:, 1], values[:, 2]
        inside = (w0 >= 0) & (w1 >= 0) & (w0 + w1 <= 1)
        pixel = (py * width + px)[inside]
        face, inverse, w0, w1 = face[inside], inverse[inside], w0[inside], w1[inside]
        # z-buffer: the nearest fragment of each pixel wins (and only where nearer than what is there).
        np.maximum.at(self.inverse_depth, pixel, inverse)
        wins = inverse >= self.inverse_depth[pixel]
        pixel, face, w0, w1 = pixel[wins], face[wins], w0[wins], w1[wins]
        shade = _corner_shades(vertices, faces, camera, smooth)[face]
        light = w0 * shade[:, 0] + w1 * shade[:, 1] + (1 - w0 - w1) * shade[:, 2]
        if lit is not None:
            light = np.where(np.asarray(lit)[face], light, 1.0)
        self.color[pixel] = np.asarray(colors, np.float64)[face] * light[:, None]
        return self


    def draw_ground(self, lo, hi, tile: float = 0.5, colors=GROUND_COLORS) -> "Canvas":
        """Draw the checkered ground z = 0 over the rectangle ``lo`` to ``hi`` ((2,) x, y, metres),
        tiles of ``tile`` m, by casting each pixel's ray onto the plane (no triangles).

        Returns:
            self.
        """
        camera = self.camera
        width, height = camera.size
        focal = 0.5 * height / np.tan(camera.fov_y / 2)
        px, py = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
        # Camera-space rays with depth component 1, so the hit's ray parameter is its depth.
        local = np.stack([(px - width / 2) / focal, -(py - height / 2) / focal, -np.ones_like(px)], -1).reshape(-1, 3)
        rays = local @ camera.axes()
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = -camera.eye[2] / rays[:, 2]
        hit = camera.eye[:2] + depth[:, None] * rays[:, :2]
        seen = (depth > _NEAR) & np.all((hit >= lo) & (hit <= hi), axis=1)
        inverse = np.where(seen, 1.0 / np.where(seen, depth, 1.0), 0.0)
        nearer = seen & (inverse > self.inverse_depth)
        parity = (np.floor(hit[nearer, 0] / tile) + np.floor(hit[nearer, 1] / tile)).astype(np.int64) % 2
        self.inverse_depth[nearer] = inverse[nearer]
        self.color[nearer] = np.asarray(colors, np.float64)[parity]
        return self


def _screen_affine(xs: np.ndarray, ys: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """(F, 3, 3) coefficients (a, b, c) with value = a x + b y + c at pixel (x, y), for the
    barycentric weights of corners 0 and 1 and for 1 / depth, of triangles with screen corners
    ``xs, ys: (F, 3)`` and ``depth: (F, 3)``."""
    x0, x1, x2 = xs.T
    y0, y1, y2 = ys.T
    area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
    w0 = np.stack([y1 - y2, x2 - x1, x1 * y2 - x2 * y1], 1) / area[:, None]
    w1 = np.stack([y2 - y0, x0 - x2, x2 * y0 - x0 * y2], 1) / area[:, None]
    i0, i1, i2 = (1.0 / depth).T
    inverse = w0 * (i0 - i2)[:, None] + w1 * (i1 - i2)[:, None]
    inverse[:, 2] += i2
    return np.stack([w0, w1, inverse], 1)


def _corner_shades(vertices, faces, camera: Camera, smooth: bool) -> np.ndarray:
    """(F, 3) light at each triangle corner: two-sided lambert from over the camera's shoulder,
    of the face normal, or (``smooth``) of the area-weighted vertex normal."""
    a, b, c = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    u, v = b - a, c - a
    normals = np.stack([u[:, 1] * v[:, 2] - u[:, 2] * v[:, 1], u[:, 2] * v[:, 0] - u[:, 0] * v[:, 2], u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]], 1)
    if smooth:
        corners = faces.reshape(-1)
        normals = np.stack([np.bincount(corners, np.repeat(normals[:, k], 3), minlength=len(vertices)) for k in range(3)], 1)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-20)
    right, _, back = camera.axes()
    light = back + 0.3 * right + np.array([0.0, 0.0, 0.6])
    shade = 0.35 + 0.65 * np.abs(normals @ (light / np.linalg.norm(light)))
    return shade[faces] if smooth else np.repeat(shade[:, None], 3, axis=1)


def rasterise(vertices, faces, colors, camera: Camera, background=BACKGROUND, lit=None, smooth=False) -> np.ndarray:
    """Draw triangles with a z-buffer on a blank image.

    Args:
        vertices: (N, 3) world positions, metres. faces: (F, 3) int indices into them.
        colors: (F, 3) float RGB in [0, 1] per face.
        camera: the view; its size gives the image's.
        background: RGB in [0, 1] where nothing is drawn.
        lit: (F,) bool, False for faces drawn in their flat colour; default all lit.
        smooth: light interpolated from vertex normals, else per face.
    Returns:
        (height, width, 3) uint8 image.
    """
    return Canvas(camera, background).draw(vertices, faces, colors, lit, smooth).image()


class MotionRenderer:
    """Renders the frames of one motion's scene from one fixed camera (azimuth ``yaw``, elevation ``pitch``).

    The static parts (ground, table, object) are drawn once; each frame draws the posed body over them.
    """

    def __init__(self, meshes: MotionMeshes, size=(640, 480), yaw: float = -1.1, pitch: float = 0.35):
        if len(size) != 2 or min(size) < 8:
            raise ValueError(f"size must be (width, height) of at least 8 pixels each, got {size}")
        self.meshes = meshes
        bounds = meshes.bounds()
        self.camera = camera_for(bounds, size, yaw, pitch)
        self.static = Canvas(self.camera)
        # The viewer's ground: the scene's footprint plus 2 m, on whole 0.5 m tiles.
        self.static.draw_ground(np.floor(bounds[0, :2] / 0.5 - 4) * 0.5, np.ceil(bounds[1, :2] / 0.5 + 4) * 0.5)
        for vertices, faces, color in (
            (meshes.table_vertices, meshes.table_faces, TABLE_COLOR),
            (meshes.object_vertices, meshes.object_faces, OBJECT_COLOR),
        ):
            self.static.draw(vertices, faces, np.tile(color, (len(faces), 1)))
        self.body_colors = np.tile(BODY_COLOR, (len(meshes.body_faces), 1))
        # Back faces of the body are skipped (half the work) only where its mesh is closed and
        # wound outward (Anny's is); otherwise its inside could show through an opening.
        rest = trimesh.Trimesh(meshes.body_vertices[0], meshes.body_faces, process=False)
        self.cull_body = bool(rest.is_watertight and rest.is_winding_consistent and rest.volume > 0)

    def frame(self, t: int) -> np.ndarray:
        """(height, width, 3) uint8 image of frame ``t``."""
        if not 0 <= t < self.meshes.length:
            raise ValueError(f"frame must be in [0, {self.meshes.length}), got {t}")
        # The camera is fixed, so ground, table and object are drawn once; each frame draws the body over them.
        canvas = self.static.copy()
        return canvas.draw(self.meshes.body_vertices[t], self.meshes.body_faces, self.body_colors, smooth=True, cull=self.cull_body).image()
