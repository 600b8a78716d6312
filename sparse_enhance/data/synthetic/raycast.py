"""Vectorised ray casting against the scene's analytic primitives and the ground plane.

Each primitive is cast only within the rectangle of rays its bounding box covers (the image
rectangle for the camera, the beam x azimuth rectangle for the LiDAR).
"""

import dataclasses
import math

import numpy as np

from sparse_enhance.data.synthetic.scene import _KIND_BOX, _KIND_CYL, _Prims

_SKY, _GROUND = -1, -2

_EPS = 1e-3


def _hit(kind: int, c: np.ndarray, yaw: float, half: np.ndarray, dx: np.ndarray,
         dy: np.ndarray, dz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Intersect rays from the origin with one primitive whose centre is ``c`` (rel. origin).

    Returns:
        (t, face): ray parameter (inf on a miss) and face id, arrays shaped like ``dx``.
    """
    with np.errstate(divide='ignore', invalid='ignore', over='ignore'):
        if kind == _KIND_BOX:
            cs, sn = math.cos(yaw), math.sin(yaw)
            lx = cs * dx + sn * dy
            ly = cs * dy - sn * dx
            ox = -(cs * c[0] + sn * c[1])
            oy = -(cs * c[1] - sn * c[0])
            oz = -c[2]
            near = None
            far = None
            faces = None
            for axis, (d, o, h) in enumerate(((lx, ox, half[0]), (ly, oy, half[1]),
                                              (dz, oz, half[2]))):
                inv = np.float32(1.0) / d
                t1 = (np.float32(-h - o)) * inv
                t2 = (np.float32(h - o)) * inv
                tn = np.minimum(t1, t2)
                tf = np.maximum(t1, t2)
                face = np.where(d < 0, np.int8(2 * axis), np.int8(2 * axis + 1))
                if near is None:
                    near, far, faces = tn, tf, face
                else:
                    better = tn > near
                    near = np.where(better, tn, near)
                    faces = np.where(better, face, faces)
                    far = np.minimum(far, tf)
            ok = (near <= far) & (near > _EPS)
            return np.where(ok, near, np.float32(np.inf)), faces
        if kind == _KIND_CYL:
            ox, oy, oz = -c[0], -c[1], -c[2]
            r, hh = half[0], half[2]
            a = dx * dx + dy * dy
            b = 2.0 * (ox * dx + oy * dy)
            cc = ox * ox + oy * oy - r * r
            disc = b * b - 4.0 * a * cc
            ts = (-b - np.sqrt(disc)) / (2.0 * a)
            zs = oz + ts * dz
            side = (disc >= 0) & (ts > _EPS) & (np.abs(zs) <= hh)
            tt = (hh - oz) / dz
            xt, yt = ox + tt * dx, oy + tt * dy
            top = (tt > _EPS) & (xt * xt + yt * yt <= r * r)
            t = np.where(side, ts, np.float32(np.inf))
            use_top = top & (tt < t)
            t = np.where(use_top, tt, t).astype(np.float32)
            return t, use_top.astype(np.int8)
        ox, oy, oz = -c[0], -c[1], -c[2]
        r = half[0]
        a = dx * dx + dy * dy + dz * dz
        b = 2.0 * (ox * dx + oy * dy + oz * dz)
        cc = ox * ox + oy * oy + oz * oz - r * r
        disc = b * b - 4.0 * a * cc
        t = (-b - np.sqrt(disc)) / (2.0 * a)
        ok = (disc >= 0) & (t > _EPS)
        return np.where(ok, t, np.float32(np.inf)).astype(np.float32), np.zeros(t.shape, np.int8)


@dataclasses.dataclass
class _Hits:
    """Nearest hits of a set of rays (arrays of one shape)."""

    t: np.ndarray  # float32 ray parameter, inf = sky
    pid: np.ndarray  # int32 primitive index, -2 ground, -1 sky
    face: np.ndarray  # int8 face id


def _ground(origin_z: float, dz: np.ndarray, far: float) -> _Hits:
    with np.errstate(divide='ignore', invalid='ignore'):
        t = (np.float32(-origin_z) / dz).astype(np.float32)
    d_len_ok = (dz < 0) & (t < far)
    t = np.where(d_len_ok, t, np.float32(np.inf))
    pid = np.where(d_len_ok, np.int32(_GROUND), np.int32(_SKY))
    return _Hits(t, pid, np.zeros(t.shape, np.int8))


def _cast_grid(dirs: tuple, prims: _Prims, rel: np.ndarray, rects: np.ndarray,
               hits: _Hits) -> None:
    """Cast a grid of rays (three H x W planes) against primitives, each within its rectangle.

    Args:
        dirs: (dx, dy, dz) float32 H x W ENU ray directions.
        prims: The primitives.
        rel: (P, 3) primitive centres relative to the ray origin (ENU).
        rects: (M, 5) int rows (primitive, row0, row1, col0, col1).
        hits: Updated in place.
    """
    dx, dy, dz = dirs
    for p, r0, r1, c0, c1 in rects:
        region = (slice(r0, r1), slice(c0, c1))
        t, face = _hit(int(prims.kind[p]), rel[p], float(prims.yaw[p]), prims.half[p],
                       dx[region], dy[region], dz[region])
        best = hits.t[region]
        closer = t < best
        if not closer.any():
            continue
        best[closer] = t[closer]
        hits.pid[region][closer] = p
        hits.face[region][closer] = face[closer]


def _cast_subsamples(dirs: tuple, centre_pid: np.ndarray, rows: np.ndarray, cols: np.ndarray,
                     per_pixel: int, prims: _Prims, rel: np.ndarray, hits: _Hits) -> None:
    """Cast sub-pixel rays against the primitives their pixel's 3x3 centre rays hit.

    A ray inside a pixel can only meet a surface that a neighbouring centre ray meets too
    (unless it is thinner than a pixel, and then no neighbour marks the pixel as an edge).

    Args:
        dirs: (dx, dy, dz) float32 (E * per_pixel,) ray directions, pixel-major.
        centre_pid: H x W primitive index of the centre rays.
        rows: (E,) edge pixel rows.
        cols: (E,) edge pixel columns.
        per_pixel: Sub-rays per edge pixel.
        prims: The primitives.
        rel: (P, 3) primitive centres relative to the ray origin.
        hits: (E * per_pixel,) hits, updated in place.
    """
    dx, dy, dz = dirs
    padded = np.pad(centre_pid, 1, constant_values=_SKY)
    cand = np.stack([padded[rows + 1 + a, cols + 1 + b] for a in (-1, 0, 1) for b in (-1, 0, 1)],
                    axis=1)
    cand.sort(axis=1)
    cand[:, 1:][cand[:, 1:] == cand[:, :-1]] = _SKY
    pixel, slot = np.nonzero(cand >= 0)
    pid = cand[pixel, slot]
    order = np.argsort(pid, kind='stable')
    pid, pixel = pid[order], pixel[order]
    starts = np.flatnonzero(np.diff(pid, prepend=-10))
    ends = np.append(starts[1:], pid.size)
    offsets = np.arange(per_pixel)
    for a, b in zip(starts, ends):
        p = int(pid[a])
        sel = (pixel[a:b, None] * per_pixel + offsets).reshape(-1)
        t, face = _hit(int(prims.kind[p]), rel[p], float(prims.yaw[p]), prims.half[p],
                       dx[sel], dy[sel], dz[sel])
        closer = t < hits.t[sel]
        sel = sel[closer]
        hits.t[sel] = t[closer]
        hits.pid[sel] = p
        hits.face[sel] = face[closer]


def _camera_rects(prims: _Prims, corners_cam: np.ndarray, K: np.ndarray, width: int,
                  height: int) -> np.ndarray:
    """Return (M, 5) (primitive, row0, row1, col0, col1) image rectangles, near-plane clipped."""
    near = 0.05
    z = corners_cam[..., 2]
    edges = np.array([(a, b) for a in range(8) for b in range(a + 1, 8)
                      if bin(a ^ b).count('1') == 1])
    pa, pb = corners_cam[:, edges[:, 0]], corners_cam[:, edges[:, 1]]
    za, zb = pa[..., 2], pb[..., 2]
    with np.errstate(divide='ignore', invalid='ignore'):
        f = (near - za) / (zb - za)
    crossing = ((za - near) * (zb - near) < 0)
    cross_pts = pa + f[..., None] * (pb - pa)
    pts = np.concatenate([corners_cam, cross_pts], axis=1)
    valid = np.concatenate([z >= near, crossing], axis=1)
    zz = np.where(valid, np.maximum(pts[..., 2], near), 1.0)
    u = K[0, 0] * pts[..., 0] / zz + K[0, 2]
    v = K[1, 1] * pts[..., 1] / zz + K[1, 2]
    big = 1e9
    umin = np.where(valid, u, big).min(axis=1)
    umax = np.where(valid, u, -big).max(axis=1)
    vmin = np.where(valid, v, big).min(axis=1)
    vmax = np.where(valid, v, -big).max(axis=1)
    any_valid = valid.any(axis=1)
    c0 = np.clip(np.floor(umin) - 1, 0, width).astype(np.int64)
    c1 = np.clip(np.ceil(umax) + 2, 0, width).astype(np.int64)
    r0 = np.clip(np.floor(vmin) - 1, 0, height).astype(np.int64)
    r1 = np.clip(np.ceil(vmax) + 2, 0, height).astype(np.int64)
    keep = any_valid & (c1 > c0) & (r1 > r0)
    idx = np.nonzero(keep)[0]
    return np.stack([idx, r0[idx], r1[idx], c0[idx], c1[idx]], axis=1)


def _lidar_rects(corners_velo: np.ndarray, elevations: np.ndarray, columns: int) -> np.ndarray:
    """Return (M, 5) beam x azimuth-column rectangles (conservative; seam split in two)."""
    centre = corners_velo.mean(axis=1)
    rad = np.linalg.norm(corners_velo[..., :2] - centre[:, None, :2], axis=2).max(axis=1)
    dist = np.hypot(centre[:, 0], centre[:, 1])
    dmin = np.maximum(dist - rad, 1e-3)
    dmax = dist + rad
    zmax = corners_velo[..., 2].max(axis=1)
    zmin = corners_velo[..., 2].min(axis=1)
    el_hi = np.where(zmax > 0, np.arctan2(zmax, dmin), np.arctan2(zmax, dmax))
    el_lo = np.where(zmin < 0, np.arctan2(zmin, dmin), np.arctan2(zmin, dmax))
    inside = dist <= rad
    az_c = np.arctan2(centre[:, 1], centre[:, 0])
    az = np.arctan2(corners_velo[..., 1], corners_velo[..., 0])
    rel = np.angle(np.exp(1j * (az - az_c[:, None])))
    a_lo = az_c + rel.min(axis=1)
    a_hi = az_c + rel.max(axis=1)
    full = inside | (a_hi - a_lo > math.pi)
    # Beams are sorted by decreasing elevation: rows with el in [el_lo, el_hi].
    neg = -elevations
    r0 = np.searchsorted(neg, -el_hi - 1e-4, side='left')
    r1 = np.searchsorted(neg, -el_lo + 1e-4, side='right')
    step = 2 * math.pi / columns
    # Column j looks at azimuth pi - (j + 0.5) step (clockwise spin from behind).
    c0 = np.floor((math.pi - a_hi) / step - 0.5).astype(np.int64) - 1
    c1 = np.ceil((math.pi - a_lo) / step - 0.5).astype(np.int64) + 2
    rects = []
    for p in np.nonzero(r1 > r0)[0]:
        if full[p]:
            rects.append((p, r0[p], r1[p], 0, columns))
            continue
        lo, hi = c0[p], c1[p]
        if lo < 0:
            rects.append((p, r0[p], r1[p], lo + columns, columns))
            lo = 0
        if hi > columns:
            rects.append((p, r0[p], r1[p], 0, hi - columns))
            hi = columns
        rects.append((p, r0[p], r1[p], lo, hi))
    return np.array(rects, np.int64).reshape(-1, 5)
