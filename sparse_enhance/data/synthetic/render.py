"""Camera and LiDAR of a synthetic drive: shading of ray hits and the two sensors.

The camera casts one ray through each pixel centre (which gives the exact depth ground truth)
and four more at (+-1/4, +-1/4) px where primitive, face or ground material change between
neighbours (adaptive supersampling); textures are filtered with trilinear mip-mapping.
"""

import math

import cv2
import numpy as np

from sparse_enhance.data import kitti
from sparse_enhance.data.synthetic.config import SynthConfig
from sparse_enhance.data.synthetic.materials import _to_srgb8
from sparse_enhance.data.synthetic.raycast import (
    _camera_rects, _cast_grid, _cast_subsamples, _GROUND, _ground, _Hits, _lidar_rects, _SKY)
from sparse_enhance.data.synthetic.scene import (
    _ASPHALT, _CURB_W, _KIND_BOX, _KIND_CYL, _KIND_SPHERE, _LANE_W, _Prims, _remap_points, _Scene,
    _SIDEWALK_W, _ZONE_ASPHALT, _ZONE_CURB, _ZONE_GRASS, _ZONE_SIDEWALK)

_FACE_NORMALS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]],
                         np.float32)
# Texture u per box face (faces +x, -x, +y, -y, top, bottom) as a combination of local x, y.
_FACE_UX = np.array([0, 0, -1, 1, 1, 1], np.float32)
_FACE_UY = np.array([1, -1, 0, 0, 0, 0], np.float32)


def _ground_surface(scene: _Scene, origin: np.ndarray, d: np.ndarray,
                    t: np.ndarray) -> dict:
    """Return street coordinates (s, l in m), zone and material of N ground hits of ``d``."""
    gx = origin[0] + t.astype(np.float64) * d[:, 0]
    gy = origin[1] + t.astype(np.float64) * d[:, 1]
    s, lat = scene.street_coords(gx, gy)
    inner, outer = _ASPHALT
    walk = _CURB_W + _SIDEWALK_W
    bounds = np.array([inner - walk, inner - _CURB_W, inner, outer, outer + _CURB_W,
                       outer + walk], np.float32)
    zones = np.array([_ZONE_GRASS, _ZONE_SIDEWALK, _ZONE_CURB, _ZONE_ASPHALT, _ZONE_CURB,
                      _ZONE_SIDEWALK, _ZONE_GRASS], np.int8)
    zone = zones[np.searchsorted(bounds, lat, side='right')]
    table = np.array([scene.mats['asphalt'], scene.mats['curb'], scene.mats['sidewalk'],
                      scene.mats['grass']], np.int32)
    return {'s': s, 'l': lat, 'zone': zone, 'mat': table[zone]}


def _object_surface(prims: _Prims, origin: np.ndarray, d: np.ndarray, hits: _Hits) -> dict:
    """Return normal (ENU), texture coords u, v (m), material and tint of N primitive hits."""
    tab = prims.tables(origin)
    pid = hits.pid
    face = hits.face
    p = hits.t[:, None] * d - tab['rel'][pid]
    cs, sn = tab['cos'][pid], tab['sin'][pid]
    lx = cs * p[:, 0] + sn * p[:, 1]
    ly = cs * p[:, 1] - sn * p[:, 0]
    lz = p[:, 2]
    half = tab['half'][pid]
    # Box formulas for all, then cylinders and spheres (few samples) overwrite theirs.
    # u runs to the viewer's right on each vertical face so photos are not mirrored.
    uu = _FACE_UX[face] * lx + _FACE_UY[face] * ly
    vv = np.where(face >= 4, ly, lz + half[:, 2])
    nl = _FACE_NORMALS[face]
    kind = tab['kind'][pid]
    other = np.nonzero(kind != _KIND_BOX)[0]
    if other.size:
        ox, oy, oz = lx[other], ly[other], lz[other]
        radius = half[other, 0]
        sphere = kind[other] == _KIND_SPHERE
        top = (face[other] == 1) & ~sphere
        ang = np.arctan2(oy, ox)
        rr = np.maximum(np.hypot(ox, oy), 1e-6)
        n_other = np.stack([ox / rr, oy / rr, np.zeros_like(rr)], axis=1)
        n_other[top] = (0.0, 0.0, 1.0)
        n_other[sphere] = np.stack([ox, oy, oz], axis=1)[sphere] / radius[sphere, None]
        u_other = np.where(top, ox, ang * radius)
        v_other = np.where(top, oy, vv[other])
        v_other = np.where(sphere, np.arcsin(np.clip(oz / radius, -1, 1)) * radius, v_other)
        uu[other] = u_other
        vv[other] = v_other
        nl[other] = n_other
    normal = np.stack([cs * nl[:, 0] - sn * nl[:, 1], sn * nl[:, 0] + cs * nl[:, 1], nl[:, 2]],
                      axis=1)
    is_top = np.where(kind == _KIND_BOX, face == 4, (kind == _KIND_CYL) & (face == 1))
    return {'normal': normal, 'u': uu + tab['uoff'][pid], 'v': vv,
            'mat': np.where(is_top, tab['mat_top'][pid], tab['mat_side'][pid]),
            'tint': tab['tint'][pid]}


def _lane_marking(s: np.ndarray, lat: np.ndarray, footprint: np.ndarray) -> np.ndarray:
    """Coverage in [0, 1] of the painted lines (box-filtered over the pixel footprint)."""
    def band(x: np.ndarray, half_width: float) -> np.ndarray:
        return np.clip(0.5 + (half_width - np.abs(x)) / np.maximum(footprint, 1e-3), 0, 1)

    edge = np.maximum(band(lat + _LANE_W / 2, 0.075), band(lat - 1.5 * _LANE_W, 0.075))
    phase = np.mod(s, 9.0) - 1.5  # 3 m dashes every 9 m
    dash = band(phase, 1.5)
    centre = band(lat - _LANE_W / 2, 0.06) * dash
    return np.maximum(edge, centre)


def _sample_materials(scene: _Scene, mats: np.ndarray, u: np.ndarray, v: np.ndarray,
                      footprint: np.ndarray) -> np.ndarray:
    """Trilinearly mip-mapped texture colour (N, 3) float32 in [0, 1] at (u, v) metres."""
    n = u.shape[0]
    out = np.zeros((n, 3), np.float32)
    order = np.argsort(mats.astype(np.int16), kind='stable')
    bounds = np.searchsorted(mats[order], np.arange(len(scene.materials) + 1))
    for m, material in enumerate(scene.materials):
        sel = order[bounds[m]:bounds[m + 1]]
        if sel.size == 0:
            continue
        levels = material.levels
        h0, w0 = levels[0].shape[:2]
        x0 = np.mod(u[sel] / material.texel_m, w0)
        y0 = np.mod(-v[sel] / material.texel_m, h0)
        lod = np.log2(np.maximum(footprint[sel] / material.texel_m, 1e-6))
        lod = np.clip(lod, 0, len(levels) - 1.001)
        base = lod.astype(np.int64)
        frac = (lod - base).astype(np.float32)
        colour = np.zeros((sel.size, 3), np.float32)
        for lvl in np.nonzero(np.bincount(base))[0]:
            group = np.nonzero(base == lvl)[0]
            gx, gy, gf = x0[group] + 0.5, y0[group] + 0.5, frac[group, None]
            acc = np.zeros((group.size, 3), np.float32)
            for k, weight in ((lvl, 1.0 - gf), (lvl + 1, gf)):
                tex = levels[k]
                mx = (gx * (tex.shape[1] / w0) - 0.5).astype(np.float32)
                my = (gy * (tex.shape[0] / h0) - 0.5).astype(np.float32)
                acc += weight * _remap_points(tex, mx, my, cv2.BORDER_WRAP)
            colour[group] = acc
        out[sel] = colour
    return out * np.float32(1.0 / 255.0)


def _shade(scene: _Scene, prims: _Prims, origin: np.ndarray, d: np.ndarray, hits: _Hits,
           focal: float) -> tuple[np.ndarray, np.ndarray]:
    """Shade N rays ``d`` (N, 3) with their hits.

    Returns:
        (colour (N, 3) float32 linear RGB in [0, 1], zone (N,) int8 ground zone or -1).
    """
    n = hits.t.shape[0]
    colour = np.zeros((n, 3), np.float32)
    zone = np.full(n, -1, np.int8)
    sun = scene.sun.astype(np.float32)
    gi = np.flatnonzero(hits.pid == _GROUND)
    if gi.size:
        dg, tg = d[gi], hits.t[gi]
        ground = _ground_surface(scene, origin, dg, tg)
        d_len = np.sqrt(np.einsum('ij,ij->i', dg, dg))
        cos = np.abs(dg[:, 2]) / d_len
        # Pixel footprint on the surface; the sqrt keeps grazing ground from blurring away.
        footprint = tg * d_len / focal / np.sqrt(np.maximum(cos, 0.02))
        albedo = _sample_materials(scene, ground['mat'], ground['s'], ground['l'], footprint)
        paint = _lane_marking(ground['s'], ground['l'], footprint)
        paint *= ground['zone'] == _ZONE_ASPHALT
        white = np.array([0.9, 0.9, 0.88], np.float32)
        # Paint keeps some of the asphalt texture underneath (per sample: view-independent).
        albedo = albedo * (1 - paint[:, None]) + white * paint[:, None] * (
            0.75 + 0.8 * albedo.mean(axis=1, keepdims=True))
        light = 0.42 + 0.22 + 0.75 * max(float(sun[2]), 0.0)
        colour[gi] = albedo * np.float32(light)
        zone[gi] = ground['zone']
    oi = np.flatnonzero(hits.pid >= 0)
    if oi.size:
        do = d[oi]
        sub = _Hits(hits.t[oi], hits.pid[oi], hits.face[oi])
        obj = _object_surface(prims, origin, do, sub)
        d_len = np.sqrt(np.einsum('ij,ij->i', do, do))
        cos = np.abs(np.einsum('ij,ij->i', obj['normal'], do)) / d_len
        footprint = sub.t * d_len / focal / np.sqrt(np.maximum(cos, 0.02))
        albedo = _sample_materials(scene, obj['mat'], obj['u'], obj['v'], footprint)
        lambert = np.maximum(obj['normal'] @ sun, 0.0)
        light = 0.42 + 0.22 * (0.5 + 0.5 * obj['normal'][:, 2]) + 0.75 * lambert
        colour[oi] = albedo * obj['tint'] * light[:, None]
    si = np.flatnonzero(hits.pid == _SKY)
    if si.size:
        ds = d[si]
        colour[si] = _sky_colour(scene, ds / np.linalg.norm(ds, axis=1, keepdims=True))
    return colour, zone


def _sky_colour(scene: _Scene, d: np.ndarray) -> np.ndarray:
    el = np.clip(d[:, 2], -1, 1)
    az = np.arctan2(d[:, 1], d[:, 0])
    h = np.sqrt(np.clip(el, 0, 1))[:, None]
    horizon = np.array([0.80, 0.85, 0.90], np.float32)
    zenith = np.array([0.33, 0.52, 0.85], np.float32)
    base = horizon * (1 - h) + zenith * h
    tex = scene.sky
    mx = ((az + math.pi) / (2 * math.pi) * tex.shape[1]).astype(np.float32)
    my = ((1 - np.clip(el, 0, 1) ** 0.6) * (tex.shape[0] - 1)).astype(np.float32)
    cover = _remap_points(tex, mx, my, cv2.BORDER_WRAP).reshape(-1, 1)
    cloud = np.array([0.95, 0.95, 0.96], np.float32)
    return base * (1 - 0.8 * cover) + cloud * 0.8 * cover


# ---------------------------------------------------------------------------------------------
# Sensors.

def _cull(prims: _Prims, origin: np.ndarray, far: float) -> np.ndarray:
    radius = np.linalg.norm(prims.half, axis=1)
    dist = np.linalg.norm(prims.centre - origin, axis=1)
    return np.nonzero(dist - radius < far)[0]


class _Renderer:
    """Camera and LiDAR of one drive (shared intrinsics, extrinsics, ray tables)."""

    def __init__(self, scene: _Scene, calib: kitti.KittiCalibration, cfg: SynthConfig) -> None:
        self.scene = scene
        self.cfg = cfg
        self.K = calib.K
        self.T_imu_cam2 = np.linalg.inv(calib.T_cam2_imu)
        self.T_imu_velo = np.linalg.inv(calib.T_velo_imu)
        u, v = np.meshgrid(np.arange(cfg.width, dtype=np.float64),
                           np.arange(cfg.height, dtype=np.float64))
        Kinv = np.linalg.inv(self.K)
        # Camera rays with unit z: the ray parameter of a hit is its depth.
        self.cam_dirs = np.stack([Kinv[0, 0] * u + Kinv[0, 1] * v + Kinv[0, 2],
                                  Kinv[1, 1] * v + Kinv[1, 2], np.ones_like(u)], axis=-1)
        upper = np.linspace(2.0, -8.33, 32)
        lower = np.linspace(-8.83, -24.8, 32)
        self.elevations = np.radians(np.concatenate([upper, lower]))
        step = 2 * math.pi / cfg.lidar_columns
        self.azimuths = math.pi - (np.arange(cfg.lidar_columns) + 0.5) * step
        el, az = np.meshgrid(self.elevations, self.azimuths, indexing='ij')
        self.lidar_dirs = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az),
                                    np.sin(el)], axis=-1)

    def camera(self, prims: _Prims, T_enu_cam: np.ndarray) -> tuple:
        """Render one frame: (rgb H x W x 3 uint8, depth H x W float32, moving H x W bool)."""
        cfg = self.cfg
        R, origin = T_enu_cam[:3, :3], T_enu_cam[:3, 3]
        near = prims.take(_cull(prims, origin, cfg.camera_far_m))
        rel = near.centre - origin
        corners_cam = (near.corners() - origin) @ R
        rects = _camera_rects(near, corners_cam, self.K, cfg.width, cfg.height)
        d = (self.cam_dirs @ R.T).astype(np.float32)
        planes = (np.ascontiguousarray(d[..., 0]), np.ascontiguousarray(d[..., 1]),
                  np.ascontiguousarray(d[..., 2]))
        hits = _ground(origin[2], planes[2], 4000.0)
        _cast_grid(planes, near, rel, rects, hits)
        flat = _Hits(hits.t.reshape(-1), hits.pid.reshape(-1), hits.face.reshape(-1))
        colour, zone = _shade(self.scene, near, origin, d.reshape(-1, 3), flat, self.K[0, 0])
        # Adaptive supersampling where primitive, face or ground zone changes.
        key = (flat.pid.astype(np.int64) * 16 + np.where(
            flat.pid == _GROUND, zone, flat.face)).reshape(cfg.height, cfg.width)
        edge = np.zeros(key.shape, bool)
        edge[:, 1:] |= key[:, 1:] != key[:, :-1]
        edge[:, :-1] |= key[:, 1:] != key[:, :-1]
        edge[1:, :] |= key[1:, :] != key[:-1, :]
        edge[:-1, :] |= key[1:, :] != key[:-1, :]
        rows, cols = np.nonzero(edge)
        colour = colour.reshape(cfg.height, cfg.width, 3)
        if rows.size:
            offs = np.array([[-0.25, -0.25], [0.25, -0.25], [-0.25, 0.25], [0.25, 0.25]])
            su = (cols[:, None] + offs[None, :, 0]).reshape(-1)
            sv = (rows[:, None] + offs[None, :, 1]).reshape(-1)
            Kinv = np.linalg.inv(self.K)
            dc = np.stack([Kinv[0, 0] * su + Kinv[0, 1] * sv + Kinv[0, 2],
                           Kinv[1, 1] * sv + Kinv[1, 2], np.ones_like(su)], axis=-1)
            ds = (dc @ R.T).astype(np.float32)
            sub_planes = (ds[:, 0].copy(), ds[:, 1].copy(), ds[:, 2].copy())
            sub = _ground(origin[2], sub_planes[2], 4000.0)
            _cast_subsamples(sub_planes, hits.pid, rows, cols, 4, near, rel, sub)
            sub_colour, _ = _shade(self.scene, near, origin, ds, sub, self.K[0, 0])
            sub_mean = sub_colour.reshape(-1, 4, 3).mean(axis=1)
            colour[rows, cols] = 0.2 * colour[rows, cols] + 0.8 * sub_mean
        depth = np.where(np.isfinite(hits.t) & (hits.pid != _SKY), hits.t, 0.0).astype(
            np.float32)
        moving = np.zeros(hits.pid.shape, bool)
        obj = hits.pid >= 0
        moving[obj] = near.vehicle[hits.pid[obj]] >= 0
        return _to_srgb8(colour), depth, moving

    def lidar(self, prims: _Prims, T_enu_velo: np.ndarray, rng: np.random.Generator) -> tuple:
        """Sweep once: (N x 4 float32 points in the velo frame, N int64 beam*cols+col keys)."""
        cfg = self.cfg
        R, origin = T_enu_velo[:3, :3], T_enu_velo[:3, 3]
        near = prims.take(_cull(prims, origin, cfg.lidar_range_m))
        rel = near.centre - origin
        corners_velo = (near.corners() - origin) @ R
        rects = _lidar_rects(corners_velo, self.elevations, cfg.lidar_columns)
        d = (self.lidar_dirs @ R.T).astype(np.float32)
        planes = (np.ascontiguousarray(d[..., 0]), np.ascontiguousarray(d[..., 1]),
                  np.ascontiguousarray(d[..., 2]))
        hits = _ground(origin[2], planes[2], cfg.lidar_range_m)
        _cast_grid(planes, near, rel, rects, hits)
        flat = _Hits(hits.t.reshape(-1), hits.pid.reshape(-1), hits.face.reshape(-1))
        valid = np.isfinite(flat.t) & (flat.t < cfg.lidar_range_m) & (flat.t > 0.9)
        idx = np.nonzero(valid)[0]
        sub = _Hits(flat.t[idx], flat.pid[idx], flat.face[idx])
        dirs = d.reshape(-1, 3)[idx]
        refl_table = np.array([m.reflectance for m in self.scene.materials], np.float32)
        refl = np.zeros(idx.shape, np.float32)
        cos = np.ones(idx.shape, np.float32)
        gi = np.flatnonzero(sub.pid == _GROUND)
        if gi.size:
            ground = _ground_surface(self.scene, origin, dirs[gi], sub.t[gi])
            paint = _lane_marking(ground['s'], ground['l'], np.full(gi.size, 0.02, np.float32))
            paint *= ground['zone'] == _ZONE_ASPHALT
            refl[gi] = refl_table[ground['mat']] * (1 - paint) + 0.85 * paint
            cos[gi] = np.abs(dirs[gi, 2])
        oi = np.flatnonzero(sub.pid >= 0)
        if oi.size:
            obj = _object_surface(near, origin, dirs[oi],
                                  _Hits(sub.t[oi], sub.pid[oi], sub.face[oi]))
            refl[oi] = refl_table[obj['mat']]
            cos[oi] = np.abs(np.einsum('ij,ij->i', obj['normal'], dirs[oi]))
        # Dropouts: weak echoes at grazing incidence, long range and on dark surfaces.
        rng_t = sub.t
        echo = refl * np.sqrt(cos) / (1.0 + (rng_t / 60.0) ** 2)
        keep = rng.uniform(size=echo.shape) < np.clip(echo * 3.3, 0.0, 0.97)
        noisy = rng_t + rng.normal(0.0, cfg.lidar_noise_m, size=rng_t.shape)
        intensity = np.clip(refl * (0.4 + 0.6 * cos) + rng.normal(0, 0.02, refl.shape), 0, 1)
        local = self.lidar_dirs.reshape(-1, 3)[idx]
        pts = np.concatenate([local * noisy[:, None], intensity[:, None]], axis=1)
        return pts[keep].astype(np.float32), idx[keep]
