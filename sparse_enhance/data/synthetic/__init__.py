"""Synthetic KITTI-like drives with the ground truth KITTI lacks (poses, dense depth, motion).

A drive is a procedurally laid out street (asphalt with lane markings, sidewalks, grass,
building façades at varying setbacks, parked cars, street lamps and trees, optionally moving
vehicles), textured with the photographs bundled in scikit-image plus procedural detail. It is
seen by the rectified colour camera 2 and the HDL-64E of KITTI's 2011_09_26 calibration and by
a simulated OXTS RT3003, and written in the KITTI raw layout (``kitti.KittiDrive`` reads it)
plus a ``ground_truth/`` folder, documented in the ``README.md`` written there.

Rendering is vectorised ray casting against analytic primitives (ground plane, yawed boxes,
vertical cylinders, spheres), culled per primitive to the rectangle of rays its bounding box
covers (image rectangle for the camera, beam x azimuth rectangle for the LiDAR). The camera
casts one ray through each pixel centre (which gives the exact depth ground truth) and four
more at (+-1/4, +-1/4) px where primitive, face or ground material change between neighbours
(adaptive supersampling); textures are filtered with trilinear mip-mapping.

Frames (KITTI's): ``imu`` x forward, y left, z up; ``velo`` likewise; ``cam2`` x right, y down,
z forward. The scene lives in a local east-north-up frame ``enu`` whose origin is the ground
point below the IMU at the first frame; ``world`` of the ground truth is the IMU frame of the
first frame (the frame ``kitti.oxts_poses`` expresses poses in).

Modules, in the order a drive is made: ``config`` (``SynthConfig``), ``trajectory`` (the ego
drive), ``materials`` (textures), ``scene`` (street layout and moving vehicles), ``raycast``
(ray-primitive intersection and culling), ``render`` (shading, camera, LiDAR), ``oxts``
(simulated GNSS/IMU records), ``writer`` (``generate_drive``), ``ground_truth`` (the loader).
"""

from sparse_enhance.data.synthetic.config import SynthConfig
from sparse_enhance.data.synthetic.ground_truth import GroundTruth, load_ground_truth
from sparse_enhance.data.synthetic.oxts import GRAVITY_MPS2
from sparse_enhance.data.synthetic.writer import generate_drive, GENERATOR_VERSION

__all__ = ['GENERATOR_VERSION', 'GRAVITY_MPS2', 'GroundTruth', 'SynthConfig', 'generate_drive',
           'load_ground_truth']
