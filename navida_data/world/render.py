"""A grid raycaster: the first-person RGB view of a floor plan from any pose, in about 1 ms a frame.

Pinhole camera at ``CAMERA_HEIGHT_M`` with a ``HFOV_DEG`` horizontal field of view, square
pixels. Walls are cast on the grid, one ray per column (perpendicular distances, so no
fish-eye); floor and ceiling are planes. Walls carry per-room colours and textures that are
continuous in world coordinates, landmarks their own colour and texture, floors a 0.5 m checker
in the room's colour, ceilings a grid of lights, and everything dims with distance: a forward
step visibly changes perspective and a turn shifts the view sideways.

How it is fast: everything that does not depend on the pose is computed once per plan.

- Rays: all the grid lines a ray crosses are laid out at once (one ``(columns, crossings)``
  array per axis) and the first solid cell is an ``argmax``; no loop over steps.
- Floor and ceiling: a pixel row is one distance, so a pixel's world cell is a projective map of
  the screen (the ground-plane homography); one ``cv2.warpPerspective`` of the plan's per-cell
  code (room, checker parity, ceiling light) gives every floor pixel's cell, and the ceiling is
  the same map mirrored when the camera is at half the wall height.
- Walls: each texture is a periodic atlas (``TEXEL_M`` texels, ``TEXTURE_PERIOD_M`` along the
  wall) of ``TEX_LEVELS`` brightness levels, sampled by integer index with one ``cv2.remap``;
  the atlas's border marks the pixels above and below the wall.
- Colour and shading: one palette of RGBA entries, uint8, holds the floor and ceiling colour of
  every (row, cell code) pair (distance shading depends on the row only) and, rebuilt per frame,
  the wall colour of every (column, texture level) pair (shading depends on the column only); the
  frame is one gather of that palette.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from navida_data.core.actions import Pose
from navida_data.lazy import lazy
from navida_data.world.floorplan import CELL_M, COLOURS, WALL, WALL_TEXTURES, FloorPlan

cv2 = lazy("cv2")  # OpenCV loads on first use: importing this module (for options, --help) does not

WIDTH, HEIGHT = 320, 240
HFOV_DEG = 90.0
WALL_HEIGHT_M = 2.5
CAMERA_HEIGHT_M = 1.25
JPEG_QUALITY = 90
RENDER_VERSION = 2
"""Version of the rendered frames, part of the synthetic source's identity: bump it whenever the
frames change, so that an ingest refuses (and ``--overwrite`` rebuilds) a dataset of older frames
rather than mixing them. 1: the per-pixel renderer before issue 19; 2: palette, atlas and homography
renderer (textures periodic over ``TEXTURE_PERIOD_M``)."""
TEXEL_M = 0.01
TEXTURE_PERIOD_M = 2.0
"""Every texture repeats along the wall after this many metres (the atlas's width)."""
TEX_LEVELS = 32
"""Brightness levels of a texture texel: level ``l`` is ``l / (TEX_LEVELS - 1)`` of the colour."""
_OBJECT_TEXTURE = {"bookshelf": 10, "cabinet": 11, "pillar": 12, "fridge": 13, "locker": 14, "wardrobe": 15}
_KINDS = (0, 1, 2, 3, 4, 10, 11, 12, 13, 14, 15)
_NOT_WALL = 255
_NEAR_LINES = 64
_FLOOR_FADE_M, _CEIL_FADE_M, _WALL_FADE_M = 10.0, 12.0, 14.0


def _texture(kind: int, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Brightness factor of texture ``kind`` at wall coordinates ``u`` (along, m), ``v`` (height, m).

    Every pattern's period along the wall divides ``TEXTURE_PERIOD_M`` (the atlas repeats)."""
    uf = u % 1.0
    if kind == 0:  # plain: soft plaster variation
        t = 0.93 + 0.07 * np.sin(u * 3 * math.pi) * np.sin(v * 6.7)
    elif kind == 1:  # stripes: 0.25 m vertical stripes
        t = np.where((u % 0.5) < 0.25, 1.0, 0.78)
    elif kind == 2:  # bricks: 0.2 m courses, 0.5 m bricks, staggered, dark mortar
        course = np.floor(v / 0.2)
        bu = (u + 0.25 * (course % 2)) % 0.5
        t = np.where(((v % 0.2) < 0.025) | (bu < 0.025), 0.55, 0.95 - 0.08 * (course % 3 == 1))
    elif kind == 3:  # panels: 1 m panels with dark seams and a dado rail at 0.9 m
        seam = (uf < 0.04) | (np.abs(v - 0.9) < 0.035)
        t = np.where(seam, 0.5, np.where(v < 0.9, 0.82, 1.0))
    elif kind == 4:  # tiles: 2/7 m tiles
        tile = 2 / 7
        t = np.where(((u % tile) < 0.02) | ((v % tile) < 0.02), 0.65, 1.0)
    elif kind == 10:  # bookshelf: shelves every 0.4 m, 5 cm books of varying shade
        book = 0.6 + 0.4 * ((np.floor(u / 0.05) * 7 + np.floor(v / 0.4) * 3) % 5) / 4
        t = np.where((v % 0.4) < 0.05, 0.45, book)
    elif kind == 11:  # cabinet: two doors, handles, top at 1.2 m
        t = np.where(v > 1.2, 0.55, np.where(np.abs(uf % 0.5 - 0.25) < 0.015, 0.4, 1.0))
    elif kind == 12:  # pillar: vertical fluting
        t = 0.75 + 0.25 * np.abs(np.sin(u * 8 * math.pi))
    elif kind == 13:  # fridge: two doors, seam at 1.6 m
        t = np.where(np.abs(v - 1.6) < 0.03, 0.45, 1.0 - 0.1 * (v > 1.6))
    elif kind == 14:  # locker: ventilation slots
        t = np.where(((v % 0.12) < 0.04) & (v > 1.8), 0.5, np.where((u % 0.25) < 0.02, 0.55, 0.95))
    elif kind == 15:  # wardrobe: wood grain
        t = 0.8 + 0.2 * np.sin(u * 13 * math.pi + np.sin(v * 3.0) * 4)
    else:
        raise ValueError(f"unknown texture kind {kind}")
    return np.where(v < 0.1, t * 0.55, t)  # skirting board on every wall


@lru_cache(maxsize=1)
def texture_atlas() -> np.ndarray:
    """``(wall height / TEXEL_M, len(_KINDS) * period / TEXEL_M)`` uint8 texture levels, row 0 at the
    floor; kind ``_KINDS[i]`` fills the columns from ``i * period / TEXEL_M``."""
    n_u = round(TEXTURE_PERIOD_M / TEXEL_M)
    n_v = round(WALL_HEIGHT_M / TEXEL_M)
    v, u = np.meshgrid((np.arange(n_v) + 0.5) * TEXEL_M, (np.arange(n_u) + 0.5) * TEXEL_M, indexing="ij")
    levels = [np.rint(np.clip(_texture(k, u, v), 0, 1) * (TEX_LEVELS - 1)) for k in _KINDS]
    return np.ascontiguousarray(np.concatenate(levels, axis=1).astype(np.uint8))


class Renderer:
    """Renders ``WIDTH`` x ``HEIGHT`` RGB views of one floor plan (not thread-safe: one per thread)."""

    def __init__(self, plan: FloorPlan, width: int = WIDTH, height: int = HEIGHT,
                 hfov_deg: float = HFOV_DEG) -> None:
        self.plan, self.w, self.h = plan, width, height
        self.f = (width / 2) / math.tan(math.radians(hfov_deg) / 2)
        self.cy = height / 2
        self.half = height // 2
        self.offsets = ((np.arange(width) + 0.5) - width / 2) / self.f
        self.rows = (np.arange(height) + 0.5 - self.cy)[:, None]
        n_rooms = len(plan.rooms)
        self.n_rooms = n_rooms
        self.rooms_of = np.where(plan.rooms_of >= 0, plan.rooms_of, n_rooms).astype(np.int32)
        self._solid = (plan.grid != 0).astype(np.uint8)
        n_lines = max(plan.grid.shape) + 1
        self._lines_k = np.stack([np.ones(n_lines), np.arange(1, n_lines + 1)]).astype(np.float32)
        self._ray_basis = np.stack([np.ones(width), self.offsets])  # ray = forward + offset * right
        self._rows_idx = np.arange(2 * width)
        self._columns = np.arange(width)
        self._init_faces()
        self._init_planes()

    def _init_faces(self) -> None:
        """Colour and atlas column of every face a ray can hit: the walls of each room (and of no
        room, index ``n_rooms``), then each landmark."""
        plan = self.plan
        rgb = [(*COLOURS[r.colour], 0) for r in plan.rooms] + [(128, 128, 128, 0)]
        kinds = [WALL_TEXTURES.index(r.texture) for r in plan.rooms] + [0]
        rgb += [(*COLOURS[lm.colour], 0) for lm in plan.landmarks]
        kinds += [_OBJECT_TEXTURE[lm.obj] for lm in plan.landmarks]
        n_u = round(TEXTURE_PERIOD_M / TEXEL_M)
        self.face_rgb = np.array(rgb, np.float32)
        self.face_col = np.array([_KINDS.index(k) * n_u for k in kinds], np.float32)
        self.atlas = texture_atlas()
        self._n_u = n_u
        self._levels = (np.arange(TEX_LEVELS, dtype=np.float32) / (TEX_LEVELS - 1))[:, None]
        self._y1 = np.concatenate([self.rows, np.ones_like(self.rows)], axis=1).astype(np.float32)
        self._v_coef = np.full((2, self.w), CAMERA_HEIGHT_M / TEXEL_M - 0.5, np.float32)

    def _init_planes(self) -> None:
        """The per-cell code map and the pose-independent palette of floor and ceiling colours."""
        plan = self.plan
        rows, cols = plan.grid.shape
        iz, ix = np.mgrid[0:rows, 0:cols]
        parity = ((ix // 2) + (iz // 2)) % 2                    # 0.5 m checker, cell-aligned
        light = ((ix % 8) < 2) & ((iz % 8) < 2)                 # 0.5 m lights on a 2 m grid
        self.n_codes = 4 * (self.n_rooms + 1)
        if self.n_codes > 256:  # pragma: no cover - plans have at most a few dozen rooms
            raise ValueError(f"{self.n_rooms} rooms do not fit the uint8 cell code")
        self.codes = (self.rooms_of * 4 + parity * 2 + light).astype(np.uint8)
        self._outside_code = self.n_rooms * 4
        y = self.rows[:, 0]
        n_floor, n_ceil = self.h - self.half, self.half
        with np.errstate(divide="ignore"):
            fd = np.where(y[self.half:] > 0, CAMERA_HEIGHT_M * self.f / y[self.half:], np.inf)
            cd = np.where(y[:self.half] < 0, (WALL_HEIGHT_M - CAMERA_HEIGHT_M) * self.f / -y[:self.half], np.inf)
        code = np.arange(self.n_codes)
        floor_rgb = np.array([r.floor for r in plan.rooms] + [(100, 100, 100)], np.float32)
        checker = np.where((code >> 1) & 1, 0.8, 1.0)
        floor = floor_rgb[code >> 2][None] * (checker[None, :] * np.exp(-fd / _FLOOR_FADE_M)[:, None])[..., None]
        ceil = (np.where(code & 1, 250.0, 200.0)[None, :] * np.exp(-cd / _CEIL_FADE_M)[:, None])[..., None] \
            * np.array([1.0, 1.0, 0.97])
        n_wall = self.w * TEX_LEVELS
        pal = np.zeros((n_ceil * self.n_codes + n_floor * self.n_codes + n_wall, 4), np.uint8)
        pal[:n_ceil * self.n_codes, :3] = np.clip(ceil, 0, 255).reshape(-1, 3)
        pal[n_ceil * self.n_codes:-n_wall, :3] = np.clip(floor, 0, 255).reshape(-1, 3)
        self._pal = pal
        self._pal32 = pal.view(np.uint32)[:, 0]
        self._wall_pal = pal[-n_wall:].reshape(self.w, TEX_LEVELS, 4)
        self._wall_f32 = np.empty((TEX_LEVELS, self.w * 4), np.float32)
        self._wall_off = len(pal) - n_wall
        self._ceil_base = (np.arange(n_ceil) * self.n_codes)[:, None].astype(np.int32)
        self._floor_base = (n_ceil * self.n_codes + np.arange(n_floor) * self.n_codes)[:, None].astype(np.int32)
        self._wall_base = (self._wall_off + self._columns * TEX_LEVELS).astype(np.int32)[None, :]
        # the pixel rows' offsets from the horizon where floor (ceiling) rows begin
        self._y0_floor = float(y[self.half]) if n_floor else 0.5
        self._y0_ceil = float(-y[self.half - 1]) if n_ceil else 0.5

    def _first_solid(self, coef: np.ndarray, t0: np.ndarray, inv: np.ndarray,
                     n_lines: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per row of ``coef``, the first solid cell entered through grid lines ``1 .. n_lines``:
        distance along the ray (cells; inf if none) and the cell's column and row. Crossing ``k``
        is at distance ``t0 + k * inv`` and enters the cell at column ``coef[0] @ (1, k)``, row
        ``coef[1] @ (1, k)`` of the grid as an image (past the map is solid)."""
        maps = coef @ self._lines_k[:, :n_lines]
        hit = cv2.remap(self._solid, maps[0], maps[1], cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                        borderValue=1)
        first = hit.argmax(axis=1)
        r = self._rows_idx[:len(first)]
        t = np.where(hit[r, first] != 0, t0 + (first + 1) * inv, np.inf)
        return t, maps[0][r, first], maps[1][r, first]

    def _cells(self, g: np.ndarray, ray: np.ndarray) -> tuple[np.ndarray, ...]:
        """Per ray (``ray``: (2, n) x and z components; ``g``: (2, 1) position, in cells): distance
        (cells) to the first solid cell, that cell's x and z, and whether the ray enters it across a
        line of constant z. Rows ``0 .. n-1`` of the search are the lines of constant x each ray
        crosses, rows ``n .. 2n-1`` those of constant z; a few lines first, since most walls are
        near, then all of them for the rays that are not settled."""
        n = ray.shape[1]
        step = np.where(ray < 0, -1.0, 1.0)
        inv = 1.0 / np.maximum(np.abs(ray), 1e-12)
        f0 = np.floor(g)
        t0 = ((f0 + 0.5 - g) * step - 0.5) * inv                 # crossing k is at t0 + k * inv
        h0 = g[::-1] - 0.5 + t0 * ray[::-1]                      # the other axis, less 0.5 (OpenCV rounds)
        dh = inv * ray[::-1]
        coef = np.empty((2, 2 * n, 2), np.float32)
        coef[0, :n, 0], coef[0, :n, 1], coef[1, :n, 0], coef[1, :n, 1] = f0[0], step[0], h0[0], dh[0]
        coef[0, n:, 0], coef[0, n:, 1], coef[1, n:, 0], coef[1, n:, 1] = h0[1], dh[1], f0[1], step[1]
        t0, inv = t0.ravel(), inv.ravel()
        near = min(_NEAR_LINES, self._lines_k.shape[1])
        t, cx, cz = self._first_solid(coef, t0, inv, near)
        searched = t0 + near * inv
        t_col = np.minimum(t[:n], t[n:])
        far = np.flatnonzero(t_col > np.minimum(searched[:n], searched[n:]))  # a nearer line is not searched
        if len(far):
            rows = np.concatenate([far, far + n])
            t[rows], cx[rows], cz[rows] = self._first_solid(coef[:, rows], t0[rows], inv[rows],
                                                            self._lines_k.shape[1])
            t_col = np.minimum(t[:n], t[n:])
        z_side = t[n:] < t[:n]
        cell_x = np.rint(np.where(z_side, cx[n:], cx[:n])).astype(np.int64)
        cell_z = np.rint(np.where(z_side, cz[n:], cz[:n])).astype(np.int64)
        return t_col, cell_x, cell_z, z_side, step

    def _cast(self, x: float, z: float, yaw: float) -> tuple[np.ndarray, ...]:
        """Per column: perpendicular wall distance (m), position along the wall (m), side (0: a wall
        across x, 1: across z), the hit cell's grid value, the room it faces and the ray (x, z)."""
        ray = np.array([[-math.sin(yaw), math.cos(yaw)], [-math.cos(yaw), -math.sin(yaw)]]) @ self._ray_basis
        g = np.array([[x / CELL_M], [z / CELL_M]])
        t, map_x, map_z, z_side, step = self._cells(g, ray)
        perp = np.maximum(t, 1e-3)
        at = g[::-1] + perp * ray[::-1]                          # (z, x) of the hit
        wall_u = np.where(z_side, at[1], at[0]) * CELL_M
        # the free cell the ray came from tells which room's face it sees
        prev_x = map_x - np.where(z_side, 0, step[0]).astype(np.int64)
        prev_z = map_z - np.where(z_side, step[1], 0).astype(np.int64)
        return (perp * CELL_M, wall_u, z_side.astype(np.int8), self.plan.grid[map_z, map_x],
                self.rooms_of[prev_z, prev_x], ray[0], ray[1])

    def _plane_codes(self, pose: Pose, height_m: float, y0: float, n_rows: int) -> np.ndarray:
        """The cell code under each pixel of a plane ``height_m`` from the camera: row ``v`` of the
        result is the screen row ``y0 + v`` pixels from the horizon, away from it."""
        k = height_m * self.f / CELL_M
        gx, gz = pose.x / CELL_M, pose.z / CELL_M
        dx, dz = -math.sin(pose.yaw), -math.cos(pose.yaw)
        rx, rz = math.cos(pose.yaw), -math.sin(pose.yaw)
        c0 = (0.5 - self.w / 2) / self.f
        # cell = g + k * (forward + right * (u + c0 * f) / f) / (v + y0), minus 0.5: OpenCV rounds
        m = np.array([[k * rx / self.f, gx - 0.5, (gx - 0.5) * y0 + k * (dx + rx * c0)],
                      [k * rz / self.f, gz - 0.5, (gz - 0.5) * y0 + k * (dz + rz * c0)],
                      [0.0, 1.0, y0]])
        return cv2.warpPerspective(self.codes, m, (self.w, n_rows),
                                   flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                                   borderMode=cv2.BORDER_CONSTANT, borderValue=self._outside_code)

    def _rgba(self, pose: Pose) -> np.ndarray:
        """The (HEIGHT, WIDTH, 4) uint8 RGBA view (alpha unused)."""
        dist, wall_u, side, material, room, _, _ = self._cast(pose.x, pose.z, pose.yaw)
        n_floor, n_ceil = self.h - self.half, self.half
        floor_h, ceil_h = CAMERA_HEIGHT_M, WALL_HEIGHT_M - CAMERA_HEIGHT_M
        idx = np.empty((self.h, self.w), np.int32)
        floor = self._plane_codes(pose, floor_h, self._y0_floor, n_floor)
        np.add(self._floor_base, floor, out=idx[self.half:])
        if floor_h == ceil_h and self._y0_floor == self._y0_ceil and n_ceil <= n_floor:
            ceil = floor[n_ceil - 1::-1] if n_ceil else floor[:0]
        else:
            ceil = self._plane_codes(pose, ceil_h, self._y0_ceil, n_ceil)[::-1]
        np.add(self._ceil_base, ceil, out=idx[:self.half])
        # walls: texture level of each pixel (or _NOT_WALL above and below the wall)
        face = np.where(material >= 2, self.n_rooms + 1 + (material - 2), room)
        u_texel = np.floor(wall_u / TEXEL_M).astype(np.int64) % self._n_u
        map_x = np.empty((self.h, self.w), np.float32)
        map_x[:] = self.face_col[face] + u_texel
        # texel row of each pixel: CAMERA_HEIGHT_M - y * dist / f metres up the wall (-0.5: OpenCV rounds)
        self._v_coef[0] = -dist / (self.f * TEXEL_M)
        map_y = self._y1 @ self._v_coef
        tex = cv2.remap(self.atlas, map_x, map_y, cv2.INTER_NEAREST,
                        borderMode=cv2.BORDER_CONSTANT, borderValue=_NOT_WALL)
        shade = np.where(side == 1, 0.8, 1.0) * np.exp(-dist / _WALL_FADE_M)
        # colours <= 255 times shade and level <= 1: no clipping; computed (level, column), stored transposed
        np.multiply(self._levels, (self.face_rgb[face] * shade[:, None].astype(np.float32)).reshape(1, -1),
                    out=self._wall_f32)
        self._wall_pal[:] = cv2.transpose(self._wall_f32.astype(np.uint8).reshape(TEX_LEVELS, self.w, 4))
        cv2.copyTo(self._wall_base + tex, (tex != _NOT_WALL).view(np.uint8), idx)
        return np.take(self._pal32, idx, mode="clip").view(np.uint8).reshape(self.h, self.w, 4)

    def render(self, pose: Pose) -> np.ndarray:
        """The (HEIGHT, WIDTH, 3) uint8 RGB view from ``pose`` (x, z on the floor, yaw)."""
        return cv2.cvtColor(self._rgba(pose), cv2.COLOR_RGBA2RGB)

    def render_jpeg(self, pose: Pose, quality: int = JPEG_QUALITY) -> bytes:
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(self._rgba(pose), cv2.COLOR_RGBA2BGR),
                               [cv2.IMWRITE_JPEG_QUALITY, quality])
        if not ok:  # pragma: no cover - OpenCV only fails on invalid arrays
            raise RuntimeError("JPEG encoding failed")
        return buf.tobytes()


def is_free(plan: FloorPlan, x: float, z: float) -> bool:
    r, c = int(z // CELL_M), int(x // CELL_M)
    rows, cols = plan.grid.shape
    return 0 <= r < rows and 0 <= c < cols and plan.grid[r, c] == 0


__all__ = ["Renderer", "WIDTH", "HEIGHT", "is_free", "WALL"]
