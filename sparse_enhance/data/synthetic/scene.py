"""The street of a synthetic drive: primitives laid out along the trajectory, moving vehicles.

Primitives are ground-standing yawed boxes, vertical cylinders and spheres in the ENU scene
frame (metres). The street runs along the driven path; street coordinates (s, l) are the arc
length along the path and the lateral offset (left positive) from it.
"""

import dataclasses
import math

import cv2
import numpy as np

from sparse_enhance.data.synthetic.materials import (
    _build_materials, _FACADES, _MATERIAL_NAMES, _sky_texture)
from sparse_enhance.data.synthetic.trajectory import _cumtrapz, _FINE_DT_S, _Trajectory
from sparse_enhance.errors import ConfigError

_LANE_W = 3.5
_ASPHALT = (-4.25, 7.5)
_CURB_W = 0.25
_SIDEWALK_W = 3.25
_ZONE_ASPHALT, _ZONE_CURB, _ZONE_SIDEWALK, _ZONE_GRASS = 0, 1, 2, 3
_KIND_BOX, _KIND_CYL, _KIND_SPHERE = 0, 1, 2


@dataclasses.dataclass
class _Prims:
    """A set of primitives as parallel arrays (P entries); frames: ENU metres."""

    kind: np.ndarray  # (P,) int8: 0 box, 1 vertical cylinder, 2 sphere
    centre: np.ndarray  # (P, 3) float64
    yaw: np.ndarray  # (P,) float64 (boxes)
    half: np.ndarray  # (P, 3) box half extents; cylinder (r, r, half height); sphere (r, r, r)
    mat_side: np.ndarray  # (P,) int32
    mat_top: np.ndarray  # (P,) int32
    tint: np.ndarray  # (P, 3) float32
    uoff: np.ndarray  # (P,) float64 texture offset in m
    vehicle: np.ndarray  # (P,) int32 moving vehicle id, -1 static

    @staticmethod
    def concat(parts: list) -> '_Prims':
        fields = [f.name for f in dataclasses.fields(_Prims)]
        return _Prims(*[np.concatenate([getattr(p, name) for p in parts]) for name in fields])

    def take(self, index: np.ndarray) -> '_Prims':
        fields = [f.name for f in dataclasses.fields(_Prims)]
        return _Prims(*[getattr(self, name)[index] for name in fields])

    def __len__(self) -> int:
        return int(self.kind.shape[0])

    def tables(self, origin: np.ndarray) -> dict:
        """Return per-primitive float32 lookup tables for shading, centres relative to origin."""
        key = tuple(origin)
        if getattr(self, '_tables_key', None) != key:
            self._tables = {
                'rel': (self.centre - origin).astype(np.float32),
                'cos': np.cos(self.yaw).astype(np.float32),
                'sin': np.sin(self.yaw).astype(np.float32),
                'half': self.half.astype(np.float32), 'kind': self.kind,
                'mat_top': self.mat_top, 'mat_side': self.mat_side, 'tint': self.tint,
                'uoff': self.uoff.astype(np.float32)}
            self._tables_key = key
        return self._tables

    def corners(self) -> np.ndarray:
        """Return (P, 8, 3) corners of each primitive's (yawed) bounding box."""
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)],
                         dtype=np.float64)
        local = signs[None] * self.half[:, None, :]
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        x = c[:, None] * local[..., 0] - s[:, None] * local[..., 1]
        y = s[:, None] * local[..., 0] + c[:, None] * local[..., 1]
        return np.stack([x, y, local[..., 2]], axis=-1) + self.centre[:, None, :]


class _PrimList:
    def __init__(self) -> None:
        self.rows: list = []

    def add(self, kind: int, centre: 'tuple | np.ndarray', yaw: float, half: tuple,
            mat_side: int, mat_top: int, tint: tuple = (1.0, 1.0, 1.0), uoff: float = 0.0,
            vehicle: int = -1) -> None:
        self.rows.append((kind, tuple(centre), yaw, tuple(half), mat_side, mat_top,
                          tuple(tint), uoff, vehicle))

    def build(self) -> _Prims:
        if not self.rows:
            return _Prims(np.zeros(0, np.int8), np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)),
                          np.zeros(0, np.int32), np.zeros(0, np.int32),
                          np.zeros((0, 3), np.float32), np.zeros(0), np.zeros(0, np.int32))
        cols = list(zip(*self.rows))
        return _Prims(np.array(cols[0], np.int8), np.array(cols[1], np.float64),
                      np.array(cols[2], np.float64), np.array(cols[3], np.float64),
                      np.array(cols[4], np.int32), np.array(cols[5], np.int32),
                      np.array(cols[6], np.float32), np.array(cols[7], np.float64),
                      np.array(cols[8], np.int32))


def _car_parts(out: _PrimList, mats: dict, xy: np.ndarray, yaw: float, size: tuple,
               colour: tuple, uoff: float, vehicle: int = -1) -> None:
    """Add one car (body, cabin, four wheels) standing on the ground at ``xy``."""
    length, width, height = size
    c, s = math.cos(yaw), math.sin(yaw)

    def at(dx: float, dy: float) -> tuple:
        return xy[0] + c * dx - s * dy, xy[1] + s * dx + c * dy

    body_h = height * 0.5
    x, y = at(0.0, 0.0)
    out.add(_KIND_BOX, (x, y, 0.3 + body_h / 2), yaw, (length / 2, width / 2, body_h / 2),
            mats['car_body'], mats['car_body'], colour, uoff, vehicle)
    cab_h = height - 0.3 - body_h
    x, y = at(-0.1 * length, 0.0)
    out.add(_KIND_BOX, (x, y, 0.3 + body_h + cab_h / 2), yaw,
            (length * 0.27, width / 2 - 0.08, cab_h / 2), mats['car_glass'], mats['car_body'],
            (1.0, 1.0, 1.0), uoff, vehicle)
    for fx in (-0.33, 0.33):
        for fy in (-0.5, 0.5):
            x, y = at(fx * length, fy * (width - 0.25))
            out.add(_KIND_BOX, (x, y, 0.32), yaw, (0.32, 0.12, 0.32), mats['tyre'],
                    mats['tyre'], (1.0, 1.0, 1.0), 0.0, vehicle)


_CAR_COLOURS = np.array([[0.9, 0.9, 0.9], [0.15, 0.15, 0.17], [0.7, 0.1, 0.1], [0.2, 0.3, 0.6],
                         [0.6, 0.6, 0.62], [0.85, 0.75, 0.3], [0.2, 0.45, 0.3]], np.float32)


class _Scene:
    """The static street around a trajectory plus the moving vehicles' motion."""

    def __init__(self, rng: np.random.Generator, traj: _Trajectory, moving: int,
                 duration_s: float, texture_rng: 'np.random.Generator | None' = None) -> None:
        from scipy.spatial import cKDTree
        self.facades = _FACADES
        self.mats = {name: k for k, name in enumerate(_MATERIAL_NAMES)}
        if texture_rng is not None:
            self.materials = _build_materials(texture_rng)
            self.sky = _sky_texture(texture_rng)
        sun_az = rng.uniform(-math.pi, math.pi)
        sun_el = math.radians(rng.uniform(30.0, 60.0))
        self.sun = np.array([math.cos(sun_el) * math.cos(sun_az),
                             math.cos(sun_el) * math.sin(sun_az), math.sin(sun_el)])
        self.path_s, self.path_xy, self.path_yaw = traj.path(0.5)
        self.tree = cKDTree(self.path_xy)
        if texture_rng is not None:
            self._build_layout_map()
        prims = _PrimList()
        mats = self.mats
        s_min, s_max = self.path_s[0], self.path_s[-1]

        def place(s: float, lat: float) -> tuple[np.ndarray, float]:
            x = np.interp(s, self.path_s, self.path_xy[:, 0])
            y = np.interp(s, self.path_s, self.path_xy[:, 1])
            yaw = float(np.interp(s, self.path_s, self.path_yaw))
            return np.array([x - lat * math.sin(yaw), y + lat * math.cos(yaw)]), yaw

        # Buildings on both sides, lot by lot, with gaps (side streets, yards).
        right_walk = _ASPHALT[0] - _CURB_W - _SIDEWALK_W
        left_walk = _ASPHALT[1] + _CURB_W + _SIDEWALK_W
        for side, edge in ((-1.0, right_walk), (1.0, left_walk)):
            s = s_min
            while s < s_max:
                lot = rng.uniform(9.0, 26.0)
                if rng.uniform() < 0.15:
                    s += rng.uniform(8.0, 16.0)
                    continue
                setback = rng.uniform(0.5, 7.0)
                depth = rng.uniform(8.0, 16.0)
                height = rng.uniform(6.0, 19.5)
                lat = edge + side * (setback + depth / 2)
                xy, yaw = place(s + lot / 2, lat)
                facade = mats[f'facade{int(rng.integers(self.facades))}']
                prims.add(_KIND_BOX, (xy[0], xy[1], height / 2), yaw,
                          (lot / 2 - 0.3, depth / 2, height / 2), facade, mats['roof'],
                          tuple(rng.uniform(0.85, 1.1, 3)), rng.uniform(0, 20))
                s += lot
        # Parked cars on both parking strips.
        for lat in (_ASPHALT[0] + 1.25, _ASPHALT[1] - 1.2):
            s = s_min
            while s < s_max:
                s += rng.uniform(5.2, 8.0)
                if rng.uniform() < 0.35:
                    continue
                size = (rng.uniform(3.9, 4.8), rng.uniform(1.7, 1.9), rng.uniform(1.4, 1.6))
                xy, yaw = place(s, lat + rng.uniform(-0.15, 0.15))
                flip = math.pi if rng.uniform() < 0.5 else 0.0
                colour = tuple(_CAR_COLOURS[rng.integers(len(_CAR_COLOURS))])
                _car_parts(prims, mats, xy, yaw + flip + rng.uniform(-0.04, 0.04), size,
                           colour, rng.uniform(0, 5))
        # Street lamps at the curb and trees on the sidewalks.
        for lat in (right_walk + 0.5, left_walk - 0.5):
            s = s_min + rng.uniform(0, 20)
            while s < s_max:
                xy, yaw = place(s, lat)
                height = rng.uniform(6.0, 8.0)
                prims.add(_KIND_CYL, (xy[0], xy[1], height / 2), 0.0, (0.09, 0.09, height / 2),
                          mats['metal'], mats['metal'])
                head, _ = place(s, lat + (1.0 if lat < 0 else -1.0))
                prims.add(_KIND_BOX, (head[0], head[1], height - 0.1), yaw, (0.35, 1.1, 0.08),
                          mats['metal'], mats['metal'], (0.8, 0.8, 0.8))
                s += rng.uniform(22.0, 32.0)
        for lat in (right_walk + 1.7, left_walk - 1.7):
            s = s_min + rng.uniform(0, 10)
            while s < s_max:
                s += rng.uniform(9.0, 18.0)
                xy, _ = place(s, lat + rng.uniform(-0.3, 0.3))
                trunk_h = rng.uniform(2.4, 3.6)
                trunk_r = rng.uniform(0.12, 0.22)
                crown = rng.uniform(1.4, 2.6)
                prims.add(_KIND_CYL, (xy[0], xy[1], trunk_h / 2), 0.0,
                          (trunk_r, trunk_r, trunk_h / 2), mats['bark'], mats['bark'],
                          uoff=rng.uniform(0, 5))
                prims.add(_KIND_SPHERE, (xy[0], xy[1], trunk_h + crown * 0.75), 0.0,
                          (crown, crown, crown), mats['foliage'], mats['foliage'],
                          tuple(rng.uniform(0.8, 1.15, 3)), rng.uniform(0, 5))
        static = prims.build()
        self.static = static.take(self._clear_of_path(static))

        # Moving vehicles: followers ahead in the ego lane and oncoming traffic.
        self.vehicles = []
        ego_s = _cumtrapz(traj.speed, _FINE_DT_S)
        ego_s -= ego_s[traj.index(0.0)]
        self._ego_s = ego_s
        self._traj = traj
        for k in range(moving):
            size = (rng.uniform(3.9, 4.8), rng.uniform(1.7, 1.9), rng.uniform(1.4, 1.6))
            colour = tuple(_CAR_COLOURS[rng.integers(len(_CAR_COLOURS))])
            if k % 2 == 0:
                gap = rng.uniform(14.0, 35.0)
                amp = rng.uniform(2.0, 6.0)
                period = rng.uniform(6.0, 14.0)
                phase = rng.uniform(0, 2 * math.pi)
                self.vehicles.append({'kind': 'lead', 'gap': gap, 'amp': amp, 'period': period,
                                      'phase': phase, 'lat': 0.0, 'size': size,
                                      'colour': colour})
            else:
                speed = rng.uniform(6.0, 14.0)
                start = rng.uniform(40.0, 40.0 + 12.0 * duration_s)
                self.vehicles.append({'kind': 'oncoming', 'start': start, 'speed': speed,
                                      'lat': _LANE_W, 'size': size, 'colour': colour})

    def _clear_of_path(self, prims: _Prims) -> np.ndarray:
        """Return indices of primitives that keep the driven path (and lanes) free."""
        keep = np.ones(len(prims), bool)
        radius = np.hypot(prims.half[:, 0], prims.half[:, 1])
        for i in range(len(prims)):
            if prims.kind[i] == _KIND_SPHERE:
                continue
            margin = 6.0 if prims.half[i, 2] > 2.5 and prims.kind[i] == _KIND_BOX else 1.3
            near = self.tree.query_ball_point(prims.centre[i, :2], radius[i] + margin)
            if not near:
                continue
            rel = self.path_xy[near] - prims.centre[i, :2]
            c, s = math.cos(prims.yaw[i]), math.sin(prims.yaw[i])
            lx, ly = c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]
            if prims.kind[i] == _KIND_CYL:
                hit = np.hypot(lx, ly) < prims.half[i, 0] + margin
            else:
                hit = (np.abs(lx) < prims.half[i, 0] + margin) & \
                      (np.abs(ly) < prims.half[i, 1] + margin)
            keep[i] = not hit.any()
        return np.nonzero(keep)[0]

    def _build_layout_map(self) -> None:
        """Tabulate street coordinates (s, l) of the ground on a 0.5 m grid (bilinear later)."""
        res = 0.5
        pad = 90.0
        lo = self.path_xy.min(axis=0) - pad
        hi = self.path_xy.max(axis=0) + pad
        shape = (int((hi[1] - lo[1]) / res) + 1, int((hi[0] - lo[0]) / res) + 1)
        if max(shape) >= 32000:  # cv2.remap's limit on the source size
            raise ConfigError(f'the drive spans {max(hi - lo):.0f} m: too long for one '
                              'street map (at most ~15 km)')
        s_map = np.zeros(shape, np.float32)
        l_map = np.full(shape, 1e4, np.float32)
        tile = 32
        for r0 in range(0, shape[0], tile):
            ys = lo[1] + res * np.arange(r0, min(r0 + tile, shape[0]))
            for c0 in range(0, shape[1], tile):
                xs = lo[0] + res * np.arange(c0, min(c0 + tile, shape[1]))
                centre = (xs.mean(), ys.mean())
                dist, _ = self.tree.query(centre)
                if dist > pad + tile * res:
                    continue
                gx, gy = np.meshgrid(xs, ys)
                pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
                _, idx = self.tree.query(pts)
                rel = pts - self.path_xy[idx]
                yaw = self.path_yaw[idx]
                c, s = np.cos(yaw), np.sin(yaw)
                along = c * rel[:, 0] + s * rel[:, 1]
                lat = -s * rel[:, 0] + c * rel[:, 1]
                s_map[r0:r0 + len(ys), c0:c0 + len(xs)] = (self.path_s[idx] + along).reshape(
                    gx.shape)
                l_map[r0:r0 + len(ys), c0:c0 + len(xs)] = lat.reshape(gx.shape)
        self.map_origin = lo
        self.map_res = res
        self.s_map = s_map
        self.l_map = l_map

    def street_coords(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return street coordinates (s, l) in m of ENU ground points (float32 arrays)."""
        mx = ((x - self.map_origin[0]) / self.map_res).astype(np.float32)
        my = ((y - self.map_origin[1]) / self.map_res).astype(np.float32)
        return _remap_points(self.s_map, mx, my, cv2.BORDER_REPLICATE), \
            _remap_points(self.l_map, mx, my, cv2.BORDER_CONSTANT, 1e4)

    def vehicle_poses(self, time_s: float) -> list:
        """Return [(xy (2,), yaw)] of the moving vehicles at ``time_s`` (s since frame 0)."""
        poses = []
        idx = int(self._traj.index(time_s))
        for v in self.vehicles:
            if v['kind'] == 'lead':
                s = self._ego_s[idx] + v['gap'] + v['amp'] * math.sin(
                    2 * math.pi * time_s / v['period'] + v['phase'])
                flip = 0.0
            else:
                s = v['start'] - v['speed'] * time_s
                flip = math.pi
            x = np.interp(s, self.path_s, self.path_xy[:, 0])
            y = np.interp(s, self.path_s, self.path_xy[:, 1])
            yaw = float(np.interp(s, self.path_s, self.path_yaw))
            lat = v['lat']
            poses.append((np.array([x - lat * math.sin(yaw), y + lat * math.cos(yaw)]),
                          yaw + flip))
        return poses

    def prims_at(self, time_s: float) -> _Prims:
        """Return the static primitives plus the moving vehicles at ``time_s``."""
        if not self.vehicles:
            return self.static
        parts = _PrimList()
        for k, (v, (xy, yaw)) in enumerate(zip(self.vehicles, self.vehicle_poses(time_s))):
            _car_parts(parts, self.mats, xy, yaw, v['size'], v['colour'], 0.0, vehicle=k)
        return _Prims.concat([self.static, parts.build()])


def _remap_points(image: np.ndarray, mx: np.ndarray, my: np.ndarray, border: int,
                  value: float = 0.0) -> np.ndarray:
    """Bilinearly sample ``image`` at N points (cv2.remap needs maps under 32767 wide)."""
    n = mx.shape[0]
    if n == 0:
        return np.zeros((0,) + image.shape[2:], image.dtype)
    cols = 1024
    rows = -(-n // cols)
    mxp = np.zeros(rows * cols, np.float32)
    myp = np.zeros(rows * cols, np.float32)
    mxp[:n] = mx
    myp[:n] = my
    mxp = mxp.reshape(rows, cols)
    myp = myp.reshape(rows, cols)
    out = cv2.remap(image, mxp, myp, cv2.INTER_LINEAR, borderMode=border, borderValue=value)
    return out.reshape((rows * cols,) + image.shape[2:])[:n]
