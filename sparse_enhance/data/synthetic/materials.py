"""Textures of a synthetic street: photographs bundled in scikit-image plus procedural detail.

Each material is a repeating texture with its mip pyramid (sRGB uint8), a texel size in metres
and a LiDAR reflectance.
"""

import dataclasses

import cv2
import numpy as np


@dataclasses.dataclass
class _Material:
    """A repeating texture with its mip pyramid (level 0 first, RGB uint8)."""

    levels: list
    texel_m: float
    reflectance: float


def _gray(image: np.ndarray) -> np.ndarray:
    if image.ndim == 3:
        image = cv2.cvtColor(np.ascontiguousarray(image[..., :3]), cv2.COLOR_RGB2GRAY)
    return image.astype(np.float32) / 255.0


def _noise(rng: np.random.Generator, shape: tuple[int, int], octaves: int = 5) -> np.ndarray:
    """Return tileable fractal value noise in about [-1, 1], float32 (procedural detail)."""
    height, width = shape
    # Summed at a quarter of the size (the finest octave still has > 3 px per cell), then
    # upsampled once with wrap-around padding so that the result stays tileable.
    h4, w4 = max(8, height // 4), max(8, width // 4)
    small = np.zeros((h4, w4), np.float32)
    amp = 1.0
    for octave in range(octaves):
        cells = 2 ** (octave + 2)
        grid = rng.standard_normal((cells, cells)).astype(np.float32)
        tiled = np.tile(grid, (2, 2))
        up = cv2.resize(tiled, (2 * w4, 2 * h4), interpolation=cv2.INTER_CUBIC)
        small += amp * up[h4 // 2:h4 // 2 + h4, w4 // 2:w4 // 2 + w4]
        amp *= 0.55
    padded = np.pad(small, 2, mode='wrap')
    sy, sx = height / h4, width / w4
    big = cv2.resize(padded, (int(round((w4 + 4) * sx)), int(round((h4 + 4) * sy))),
                     interpolation=cv2.INTER_LINEAR)
    oy, ox = int(round(2 * sy)), int(round(2 * sx))
    return big[oy:oy + height, ox:ox + width] / 2.0


def _tile_to(image: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    reps = (shape[0] // image.shape[0] + 1, shape[1] // image.shape[1] + 1)
    reps = reps + (1,) * (image.ndim - 2)
    return np.tile(image, reps)[:shape[0], :shape[1]]


def _pyramid(image: np.ndarray) -> list:
    level = np.clip(image, 0.0, 1.0).astype(np.float32)
    levels = [_to_srgb8(level)]
    while min(level.shape[:2]) > 8:
        level = cv2.pyrDown(level)
        levels.append(_to_srgb8(level))
    return levels


def _photos() -> dict:
    from skimage import data as skdata
    names = ('astronaut', 'coffee', 'chelsea', 'rocket', 'immunohistochemistry',
             'hubble_deep_field', 'retina', 'colorwheel', 'camera', 'moon', 'text', 'page',
             'clock', 'coins', 'brick', 'grass', 'gravel')
    photos = {}
    for name in names:
        image = np.asarray(getattr(skdata, name)())
        if image.ndim == 2:
            image = np.repeat(image[..., None], 3, axis=2)
        photos[name] = np.ascontiguousarray(image[..., :3]).astype(np.float32) / 255.0
    return photos


def _facade(rng: np.random.Generator, photos: dict, texel_m: float) -> np.ndarray:
    """Bake one building façade design (20 m x 20 m, row 0 = top) with windows and shops."""
    size = int(round(20.0 / texel_m))
    brick = _gray(photos['brick'] * 255)
    scale = rng.uniform(0.25, 0.4)
    brick = cv2.resize(brick, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    wall = _tile_to(brick, (size, size))
    colour = rng.choice(np.array([[0.62, 0.33, 0.25], [0.80, 0.72, 0.58], [0.60, 0.60, 0.62],
                                  [0.86, 0.84, 0.80], [0.70, 0.55, 0.40], [0.45, 0.47, 0.52]]))
    contrast = rng.uniform(0.5, 1.0)
    grime = _noise(rng, (size, size))
    base = (0.55 + contrast * (wall - wall.mean()) + 0.08 * grime)[..., None] * colour * 1.3
    image = np.clip(base, 0, 1).astype(np.float32)
    px = 1.0 / texel_m
    floor_h = rng.uniform(2.9, 3.6)
    bays = int(rng.integers(6, 10))
    bay_w = 20.0 / bays
    win_w = bay_w * rng.uniform(0.4, 0.65)
    win_h = floor_h * rng.uniform(0.4, 0.55)
    frame = np.array(rng.choice([[0.92, 0.92, 0.9], [0.25, 0.22, 0.2], [0.55, 0.35, 0.2]]))
    glass_photo = cv2.resize(photos[str(rng.choice(['hubble_deep_field', 'moon', 'coffee']))],
                             (size, size))
    glass = (0.12 + 0.25 * glass_photo * np.array([0.7, 0.8, 1.0])).astype(np.float32)
    posters = ['astronaut', 'coffee', 'chelsea', 'rocket', 'immunohistochemistry', 'retina',
               'colorwheel', 'camera', 'text', 'page', 'clock', 'coins']

    def box(z0: float, z1: float, x0: float, x1: float) -> tuple[slice, slice]:
        return (slice(max(0, int((20.0 - z1) * px)), max(0, int((20.0 - z0) * px))),
                slice(int(x0 * px), int(x1 * px)))

    floors = int(20.0 // floor_h)
    for f in range(1, floors):
        z0 = f * floor_h + 0.9
        for b in range(bays):
            x0 = b * bay_w + (bay_w - win_w) / 2
            outer = box(z0 - 0.08, z0 + win_h + 0.08, x0 - 0.08, x0 + win_w + 0.08)
            image[outer] = frame
            inner = box(z0, z0 + win_h, x0, x0 + win_w)
            image[inner] = glass[inner]
            mid = x0 + win_w / 2
            image[box(z0, z0 + win_h, mid - 0.03, mid + 0.03)] = frame
            image[box(z0 + win_h * 0.6, z0 + win_h * 0.6 + 0.05, x0, x0 + win_w)] = frame
        image[box(f * floor_h - 0.12, f * floor_h, 0, 20.0)] *= 0.8
    # Ground floor: shop windows showing photographs, and doors.
    for b in range(bays):
        x0, x1 = b * bay_w + 0.25, (b + 1) * bay_w - 0.25
        z0, z1 = 0.5, floor_h - 0.5
        if b % 3 == 2:
            image[box(0.0, 2.2, x0 + 0.3, x0 + 1.3)] = frame * 0.6
            continue
        rows, cols = box(z0, z1, x0, x1)
        photo = photos[str(rng.choice(posters))]
        h, w = rows.stop - rows.start, cols.stop - cols.start
        image[box(z0 - 0.1, z1 + 0.1, x0 - 0.1, x1 + 0.1)] = frame
        image[rows, cols] = cv2.resize(photo, (w, h), interpolation=cv2.INTER_AREA)
    return image


_FACADES = 8
_MATERIAL_NAMES = ('asphalt', 'curb', 'sidewalk', 'grass', 'roof', 'car_body',
                   'car_glass', 'tyre', 'metal', 'bark', 'foliage') + tuple(
                       f'facade{i}' for i in range(_FACADES))


def _build_materials(rng: np.random.Generator) -> list:
    """Return the materials, indexed like ``_MATERIAL_NAMES``."""
    photos = _photos()
    materials: list = []

    def add(name: str, image: np.ndarray, texel_m: float, reflectance: float) -> None:
        assert _MATERIAL_NAMES[len(materials)] == name
        materials.append(_Material(_pyramid(image), texel_m, reflectance))

    gravel = _gray(photos['gravel'] * 255)
    grass = _gray(photos['grass'] * 255)
    brick = _gray(photos['brick'] * 255)
    n512 = _noise(rng, (512, 512))
    asphalt = 0.30 + 0.35 * (gravel - gravel.mean()) + 0.04 * n512
    add('asphalt', np.repeat(asphalt[..., None], 3, axis=2) * [1.0, 1.0, 1.04], 0.008, 0.12)
    curb = 0.68 + 0.3 * (gravel - gravel.mean())
    add('curb', np.repeat(curb[..., None], 3, axis=2), 0.004, 0.35)
    paving = 0.58 + 0.45 * (brick - brick.mean()) + 0.05 * n512
    add('sidewalk', paving[..., None] * np.array([1.0, 0.96, 0.9]), 0.006, 0.3)
    lawn = (0.45 + 0.7 * (grass - grass.mean()) + 0.1 * n512)[..., None]
    add('grass', lawn * np.array([0.42, 0.62, 0.24]), 0.005, 0.25)
    roof = 0.35 + 0.4 * (gravel - gravel.mean())
    add('roof', roof[..., None] * np.array([0.9, 0.85, 0.85]), 0.02, 0.15)
    paint = 0.8 + 0.06 * _noise(rng, (256, 512), 4)
    paint[:, 250:254] *= 0.4  # door seam
    paint[:, 360:364] *= 0.4
    paint[180:200, :] *= 0.85  # rocker panel
    add('car_body', np.repeat(paint[..., None], 3, axis=2), 0.01, 0.5)
    sky = cv2.resize(photos['hubble_deep_field'], (512, 256))
    add('car_glass', 0.08 + 0.25 * sky * np.array([0.6, 0.75, 1.0]), 0.01, 0.1)
    tyre = 0.1 + 0.05 * _noise(rng, (128, 128), 4)
    add('tyre', np.repeat(tyre[..., None], 3, axis=2), 0.01, 0.05)
    metal = 0.55 + 0.1 * _noise(rng, (128, 128), 4)
    add('metal', np.repeat(metal[..., None], 3, axis=2) * [0.95, 0.97, 1.0], 0.01, 0.4)
    bark = cv2.resize(gravel, (256, 1024))
    add('bark', (0.3 + 0.5 * (bark - bark.mean()))[..., None] * np.array([0.55, 0.42, 0.3]),
        0.004, 0.2)
    leaves = (0.35 + 0.9 * (grass - grass.mean()) + 0.15 * n512)[..., None]
    add('foliage', leaves * np.array([0.3, 0.55, 0.2]), 0.008, 0.3)
    for i in range(_FACADES):
        add(f'facade{i}', _facade(rng, photos, 0.02), 0.02, 0.3)
    return materials


def _sky_texture(rng: np.random.Generator) -> np.ndarray:
    """Return a 256 x 2048 float32 RGB cloud panorama (columns = azimuth, rows = elevation)."""
    clouds = _noise(rng, (256, 2048), 6)
    cover = np.clip((clouds - 0.1) * 2.5, 0, 1)[..., None]
    return cover.astype(np.float32)


def _to_srgb8(colour: np.ndarray) -> np.ndarray:
    return np.clip(colour * 255.0 + 0.5, 0, 255).astype(np.uint8)
