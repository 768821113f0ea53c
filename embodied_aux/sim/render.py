"""Batched first-person RGB renderer: a vectorised numpy ray caster with billboard sprites.

One ray per image column is marched through the 0.25 m wall grid (DDA) for all B views at once;
walls get the material of the room the ray was in before it hit (so each side of a wall shows its
own room's paint), floors and ceilings are cast per pixel and looked up per room, and objects are
billboards depth-tested per column against the walls and painted far to near. Sprites are culled
per view before drawing, which is what keeps the cost flat in the number of objects. The camera
looks slightly down (a y-shear: the horizon sits at 40 % of the image height) so the floor about
1 m ahead is in view, which ObjectNav's "within 1 m and in view" needs.

Shading uses a few quantised levels (distance fog, side shading, patterns), which keeps frames
compressible to well under 4 KB each at 64x64 with the ``frames.npz`` codec.

>>> import numpy as np
>>> from embodied_aux.sim.world import generate_house
>>> house = generate_house(0, 0)
>>> r = Renderer(house, resolution=32)
>>> x, z = house.rooms[0].centre
>>> r.render(np.array([[x, z, 0.0], [x, z, 90.0]])).shape
(2, 32, 32, 3)
"""
from __future__ import annotations

import math

import numpy as np

from embodied_aux.sim.sprites import TEXTURE_SIZE, sprite_atlas
from embodied_aux.sim.world import CAMERA_HEIGHT, CELL, WALL_HEIGHT, House

__all__ = ["Renderer", "DOOR_FRAME_COLOUR"]

DOOR_FRAME_COLOUR = (120, 80, 45)
_SHADE_LEVELS = 24.0  # quantisation of shading factors


_TEX_PER_M = 16  # texels per metre on floors and walls
_FLOOR_TEX = 32  # floor tiles repeat every 2 m
_WALL_TU, _WALL_TV = 16, 40  # wall textures: 1 m wide, 2.5 m high
_FOG_LEVELS, _FOG_STEP = 32, 0.5  # distance fog in 0.5 m bins


def _q(x: np.ndarray) -> np.ndarray:
    return np.round(x * _SHADE_LEVELS) * (1.0 / _SHADE_LEVELS)


def _fog(d: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + 0.07 * np.asarray(d))


def _floor_shades(pattern: int) -> np.ndarray:
    """float32 [32, 32] shade factors of one floor pattern over a 2 m tile, indexed [x, z]."""
    c = (np.arange(_FLOOR_TEX) + 0.5) / _TEX_PER_M
    a, b = np.meshgrid(c, c, indexing="ij")
    s = np.ones_like(a)
    if pattern == 1:  # checker tiles, 0.5 m
        s = np.where((np.floor(a * 2) + np.floor(b * 2)) % 2 == 1, 0.8, 1.0)
    elif pattern == 2:  # planks 0.2 m wide, 1 m long, staggered
        row = np.floor(b * 5)
        s = np.where(row % 2 == 1, 0.92, 1.0)
        s = np.where(((b * 5) % 1.0 < 0.3) | ((a + 0.5 * row) % 1.0 < 0.07), 0.7, s)
    elif pattern == 3:  # small tiles with grout, 0.25 m
        s = np.where(((a * 4) % 1.0 < 0.26) | ((b * 4) % 1.0 < 0.26), 0.78, 1.0)
    return s.astype(np.float32)


def _wall_texture(rgb: tuple[int, int, int], pattern: int) -> tuple[np.ndarray, np.ndarray]:
    """(colours [16, 40, 3], shades [16, 40]) of a 1 m x 2.5 m wall tile, indexed [u, v]."""
    u, v = np.meshgrid((np.arange(_WALL_TU) + 0.5) / _TEX_PER_M, (np.arange(_WALL_TV) + 0.5) / _TEX_PER_M, indexing="ij")
    col = np.broadcast_to(np.asarray(rgb, np.float32), u.shape + (3,)).copy()
    s = np.ones_like(u)
    if pattern == 1:  # vertical stripes
        s = np.where(np.floor(u * 4) % 2 == 1, 0.88, 1.0)
    elif pattern == 2:  # wainscot: darker lower panel with a rail
        col[v < 0.9] *= 0.62
        s = np.where((v > 0.9) & (v < 1.0), 0.7, 1.0)
    elif pattern == 3:  # bricks / tiles 0.25 m with mortar
        row = np.floor(v * 4)
        s = np.where(((v * 4) % 1.0 < 0.26) | (((u * 2 + 0.5 * (row % 2)) % 1.0) < 0.13), 0.8, 1.0)
    elif pattern == 4:  # wallpaper squares
        s = np.where((np.floor(u * 4) + np.floor(v * 4)) % 2 == 1, 0.9, 1.0)
    s = np.where(v < 0.12, 0.55, s)  # skirting board
    return col, s.astype(np.float32)


class Renderer:
    """Renders poses ``[B, 3]`` = (x m, z m, heading deg) of one house to uint8 ``[B, H, W, 3]``.

    Args:
        house: the house to draw.
        resolution: image side in pixels (square images; 64 by default, 224 works).
        hfov_deg: horizontal field of view.
        horizon: row of the horizon as a fraction of the height (0.5 = level camera).
    """

    def __init__(self, house: House, resolution: int = 64, hfov_deg: float = 90.0, horizon: float = 0.4) -> None:
        if resolution < 8:
            raise ValueError(f"resolution must be at least 8, got {resolution}")
        self.house = house
        self.h = self.w = int(resolution)
        self.tan_half = math.tan(math.radians(hfov_deg) / 2)
        self.f = (self.w / 2) / self.tan_half
        self.yh = horizon * self.h
        self.cam_x = ((np.arange(self.w) + 0.5) * 2 / self.w - 1) * self.tan_half
        nx, nz = house.wall.shape
        self.nx, self.nz = nx, nz
        self.wall_flat = house.wall.ravel()
        r = len(house.rooms)
        self.n_rooms = r
        # material of a cell as seen from it (its room, or the door frame r for doorway cells)
        mat = np.where(house.room_of_cell >= 0, house.room_of_cell, r).astype(np.int64)
        mat[house.door] = r
        self.mat_flat = mat.ravel()
        self.room_flat = np.where(house.room_of_cell >= 0, house.room_of_cell, r).astype(np.int32).ravel()
        # texel table: every surface point maps to one texel id; LUT[texel, fog] is its RGB
        floor_rgb = [rm.floor_colour for rm in house.rooms] + [(60, 60, 60)]
        ceil_rgb = [rm.ceiling_colour for rm in house.rooms] + [(200, 200, 200)]
        wall_rgb = [rm.wall_colour for rm in house.rooms] + [DOOR_FRAME_COLOUR]
        fpat = [rm.floor_pattern for rm in house.rooms] + [0]
        wpat = [rm.wall_pattern for rm in house.rooms] + [0]
        tf = _FLOOR_TEX
        colours, shades = [], []
        for i in range(r + 1):  # floor tiles, then ceiling tiles
            colours.append(np.broadcast_to(np.asarray(floor_rgb[i], np.float32), (tf * tf, 3)))
            shades.append(_floor_shades(fpat[i]).ravel())
        for i in range(r + 1):
            colours.append(np.broadcast_to(np.asarray(ceil_rgb[i], np.float32), (tf * tf, 3)))
            shades.append(np.full(tf * tf, 0.95, np.float32))
        self.wall_base = np.zeros((r + 1, 2), dtype=np.int32)
        base = 2 * (r + 1) * tf * tf
        for i in range(r + 1):
            rgb, sh = _wall_texture(wall_rgb[i], wpat[i])  # [TU, TV, 3], [TU, TV]
            for side, side_shade in ((0, 1.0), (1, 0.8)):
                self.wall_base[i, side] = base
                colours.append(rgb.reshape(-1, 3))
                shades.append(sh.ravel() * side_shade)
                base += rgb.shape[0] * rgb.shape[1]
        col = np.concatenate(colours).astype(np.float32)
        sh = np.concatenate(shades).astype(np.float32)
        fog = _fog((np.arange(_FOG_LEVELS) + 0.5) * _FOG_STEP).astype(np.float32)
        lut = col[:, None, :] * _q(sh[:, None, None] * fog[None, :, None])
        self.lut = np.clip(lut, 0, 255).astype(np.uint8).reshape(-1, 3)
        yc = np.arange(self.h) + 0.5
        self.row_y = yc
        below = yc > self.yh
        row_dist = np.where(below, self.f * CAMERA_HEIGHT / np.maximum(yc - self.yh, 1e-6),
                            self.f * (WALL_HEIGHT - CAMERA_HEIGHT) / np.maximum(self.yh - yc, 1e-6))
        self.row_dist = np.minimum(row_dist, 60.0).astype(np.float32)
        self.row_room_offset = np.where(below, 0, r + 1).astype(np.int32)  # ceiling tiles follow floor tiles
        self.row_fog = np.minimum(self.row_dist / _FOG_STEP, _FOG_LEVELS - 1).astype(np.int32)
        # v (height on a wall, metres) of row y for a wall at distance d is CAMERA_HEIGHT + vrow[y] * d
        self.vrow = ((self.yh - yc) / self.f).astype(np.float32)
        self.tex, pal = sprite_atlas()
        self.sprite_pal = pal.astype(np.float32)
        self.sprite_fog = _q(_fog((np.arange(_FOG_LEVELS) + 0.5) * _FOG_STEP)).astype(np.float32)
        objs = house.objects
        self.ox = np.array([o.x for o in objs], dtype=np.float64)
        self.oz = np.array([o.z for o in objs], dtype=np.float64)
        self.ow = np.array([o.w for o in objs], dtype=np.float64)
        self.od = np.array([o.d for o in objs], dtype=np.float64)
        self.oh = np.array([o.height for o in objs], dtype=np.float64)
        self.otype = np.array([o.type for o in objs], dtype=np.int64)

    # ------------------------------------------------------------------------------------------
    def _cast(self, px: np.ndarray, pz: np.ndarray, dx: np.ndarray, dz: np.ndarray) -> tuple[np.ndarray, ...]:
        """DDA over the wall grid for rays from (px, pz) (cell units) along (dx, dz)."""
        n = len(px)
        nz = self.nz
        mapx = np.floor(px).astype(np.int64)
        mapz = np.floor(pz).astype(np.int64)
        with np.errstate(divide="ignore"):
            ddx = np.where(dx == 0, 1e30, np.abs(1.0 / dx))
            ddz = np.where(dz == 0, 1e30, np.abs(1.0 / dz))
        sx = np.where(dx < 0, -nz, nz)
        sz = np.where(dz < 0, -1, 1)
        sdx = np.where(dx < 0, (px - mapx) * ddx, (mapx + 1 - px) * ddx)
        sdz = np.where(dz < 0, (pz - mapz) * ddz, (mapz + 1 - pz) * ddz)
        cell = mapx * nz + mapz
        dist = np.empty(n)
        xside = np.empty(n, dtype=bool)
        prev = np.empty(n, dtype=np.int64)
        idx = np.arange(n)
        wall = self.wall_flat
        for _ in range(self.nx + nz + 4):
            xs = sdx < sdz
            step = np.where(xs, sx, sz)
            cell = cell + step
            hit = wall[cell]
            if hit.any():
                hi = idx[hit]
                xh = xs[hit]
                xside[hi] = xh
                dist[hi] = np.where(xh, sdx[hit], sdz[hit])
                prev[hi] = cell[hit] - step[hit]
                keep = ~hit
                if not keep.any():
                    break
                idx, cell, sdx, sdz, ddx, ddz, sx, sz = (a[keep] for a in (idx, cell, sdx, sdz, ddx, ddz, sx, sz))
                xs = xs[keep]
            sdx = np.where(xs, sdx + ddx, sdx)
            sdz = np.where(xs, sdz, sdz + ddz)
        return dist, xside, prev

    def render(self, poses: np.ndarray) -> np.ndarray:
        """uint8 [B, H, W, 3] first-person views at ``poses`` [B, 3] (x, z, heading_deg)."""
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        b, w = len(poses), self.w
        x, z = poses[:, 0], poses[:, 1]
        th = np.radians(poses[:, 2])
        fx, fz = np.sin(th), np.cos(th)
        rx, rz = np.cos(th), -np.sin(th)
        dirx = fx[:, None] + rx[:, None] * self.cam_x[None, :]  # [B, W]
        dirz = fz[:, None] + rz[:, None] * self.cam_x[None, :]
        dist_c, xside, prev = self._cast(np.repeat(x / CELL, w), np.repeat(z / CELL, w), dirx.ravel(), dirz.ravel())
        d = np.maximum(dist_c * CELL, 0.05).reshape(b, w)  # perpendicular distance, metres
        xside = xside.reshape(b, w)
        mat = self.mat_flat[prev].reshape(b, w)
        u = np.where(xside, z[:, None] + d * dirz, x[:, None] + d * dirx)  # along-wall coordinate
        # walls: texel id per column plus the row's texel on the wall
        tu = (np.floor(u * _TEX_PER_M).astype(np.int32)) % _WALL_TU
        colbase = (self.wall_base[mat, xside.astype(np.int64)] + tu * _WALL_TV).astype(np.int32)  # [B, W]
        v = (self.vrow[None, :, None] * d.astype(np.float32)[:, None, :]) + np.float32(CAMERA_HEIGHT)
        tv = (v * np.float32(_TEX_PER_M)).astype(np.int32)  # [B, H, W]
        wmask = (v >= 0) & (tv < _WALL_TV)
        wall_texel = colbase[:, None, :] + tv
        col_fog = np.minimum(d / _FOG_STEP, _FOG_LEVELS - 1).astype(np.int32)
        # floor and ceiling: world point of every pixel, room and texel there
        rd = self.row_dist[None, :, None]
        dxf = dirx.astype(np.float32)[:, None, :]
        dzf = dirz.astype(np.float32)[:, None, :]
        wx = rd * dxf + x.astype(np.float32)[:, None, None]
        wz = rd * dzf + z.astype(np.float32)[:, None, None]
        cell = (wx * np.float32(1 / CELL)).astype(np.int32) * self.nz + (wz * np.float32(1 / CELL)).astype(np.int32)
        np.clip(cell, 0, len(self.room_flat) - 1, out=cell)
        room = self.room_flat[cell] + self.row_room_offset[None, :, None]
        tf = _FLOOR_TEX
        tx = (wx * np.float32(_TEX_PER_M)).astype(np.int32) & (tf - 1)
        tz = (wz * np.float32(_TEX_PER_M)).astype(np.int32) & (tf - 1)
        floor_texel = room * (tf * tf) + tx * tf + tz
        texel = np.where(wmask, wall_texel, floor_texel)
        fog = np.where(wmask, col_fog[:, None, :], self.row_fog[None, :, None])
        img = self.lut[texel * _FOG_LEVELS + fog]
        if len(self.otype):
            self._sprites(img, x, z, fx, fz, rx, rz, d)
        return img

    def _sprites(self, img: np.ndarray, x: np.ndarray, z: np.ndarray, fx: np.ndarray, fz: np.ndarray,
                 rx: np.ndarray, rz: np.ndarray, zbuf: np.ndarray) -> None:
        h, w, f, yh = self.h, self.w, self.f, self.yh
        ddx = self.ox[None, :] - x[:, None]
        ddz = self.oz[None, :] - z[:, None]
        xc = ddx * rx[:, None] + ddz * rz[:, None]
        zc = ddx * fx[:, None] + ddz * fz[:, None]
        hw = (np.abs(rx)[:, None] * self.ow[None, :] + np.abs(rz)[:, None] * self.od[None, :]) / 2
        visible = (zc > 0.15) & (np.abs(xc) - hw < zc * self.tan_half)
        bi, ki = np.nonzero(visible)
        if not len(bi):
            return
        order = np.lexsort((-zc[bi, ki], bi))
        T = TEXTURE_SIZE
        for b, k in zip(bi[order].tolist(), ki[order].tolist()):
            zz = zc[b, k]
            sx = w / 2 + f * xc[b, k] / zz
            half = f * hw[b, k] / zz
            x0, x1 = sx - half, sx + half
            top = yh - f * (self.oh[k] - CAMERA_HEIGHT) / zz
            bot = yh + f * CAMERA_HEIGHT / zz
            c0, c1 = max(0, math.ceil(x0 - 0.5)), min(w, math.ceil(x1 - 0.5))
            r0, r1 = max(0, math.ceil(top - 0.5)), min(h, math.ceil(bot - 0.5))
            if c0 >= c1 or r0 >= r1:
                continue
            vis = zbuf[b, c0:c1] > zz
            if not vis.any():
                continue
            ui = np.minimum(((np.arange(c0, c1) + 0.5 - x0) * (T / (x1 - x0))).astype(np.int64), T - 1)
            vi = np.minimum(((np.arange(r0, r1) + 0.5 - top) * (T / (bot - top))).astype(np.int64), T - 1)
            t = self.otype[k]
            sub = self.tex[t][vi[:, None], ui[None, :]]
            m = (sub > 0) & vis[None, :]
            shade = self.sprite_fog[min(int(zz / _FOG_STEP), _FOG_LEVELS - 1)]
            colours = (self.sprite_pal[t] * shade).astype(np.uint8)
            view = img[b, r0:r1, c0:c1]
            view[m] = colours[sub[m]]
