"""Calibrated cameras: the Bouguet / HumanEva model, ``.cal`` files and a default 3-camera rig.

The camera model is the one of Bouguet's Camera Calibration Toolbox (``project_points2.m``), which
HumanEva's ``ReadSpicaCalib.m`` reads (``notes/tracking_anchors.md`` §2.3):

.. math::
    X_c = R X + T, \\quad x = (X_c^{(1)}, X_c^{(2)}) / X_c^{(3)}, \\quad r^2 = x^\\top x,

    x_d = (1 + k_1 r^2 + k_2 r^4 + k_5 r^6)\\, x
          + \\begin{pmatrix} 2 k_3 x_1 x_2 + k_4 (r^2 + 2 x_1^2) \\\\
                             k_3 (r^2 + 2 x_2^2) + 2 k_4 x_1 x_2 \\end{pmatrix},

    u = f_1 (x_{d,1} + \\alpha_c x_{d,2}) + c_1, \\quad v = f_2 x_{d,2} + c_2,

with ``kc = (k1, k2, k3, k4, k5)`` in Bouguet's order: radial k1, k2, tangential k3 = p1, k4 = p2,
radial k5. OpenCV's ``(k1, k2, p1, p2, k3)`` is the same vector in the same order. The skew is
``alpha_c * fc1`` (not ``alpha_c``). World units are millimetres, Z up. Pixel coordinates are
0-based with (0, 0) at the centre of the top-left pixel, so ``image[v, u]`` indexes directly.

A HumanEva ``.cal`` file holds 22 whitespace-separated numbers:
``fc (2), cc (2), alpha_c (1), kc (5), R (9, row-major), T (3)`` (``ReadSpicaCalib.m``;
``WriteSpicaCalib.m`` writes one number per line).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gcmfa.atomic import atomic_file
from gcmfa.errors import InputError

#: Image size and frame rate of the HumanEva-I colour cameras, used by :func:`default_rig`.
DEFAULT_WIDTH = 640
DEFAULT_HEIGHT = 480
DEFAULT_FPS = 60.0


class Camera(NamedTuple):
    """One Bouguet camera (or a stack of them, with a leading camera axis on every field).

    Attributes:
      fc: focal lengths in pixels, (2,).
      cc: principal point in pixels, (2,).
      alpha_c: skew coefficient, () (the skew of the pixel axes is ``alpha_c * fc[0]``).
      kc: distortion (k1, k2, p1, p2, k5) in Bouguet's order, (5,).
      R: world-to-camera rotation, (3, 3).
      T: world-to-camera translation in mm, (3,); ``Xc = R X + T``.
    """

    fc: jax.Array
    cc: jax.Array
    alpha_c: jax.Array
    kc: jax.Array
    R: jax.Array
    T: jax.Array


def make_camera(fc, cc, alpha_c, kc, R, T, dtype=np.float64) -> Camera:
    """Build a :class:`Camera` of NumPy arrays from its parameters, checking the shapes.

    Args:
      fc: (2,); cc: (2,); alpha_c: scalar; kc: (5,); R: (3, 3); T: (3,) mm.
      dtype: floating dtype of the arrays.
    """
    cam = Camera(
        fc=np.asarray(fc, dtype).reshape(2),
        cc=np.asarray(cc, dtype).reshape(2),
        alpha_c=np.asarray(alpha_c, dtype).reshape(()),
        kc=np.asarray(kc, dtype).reshape(5),
        R=np.asarray(R, dtype).reshape(3, 3),
        T=np.asarray(T, dtype).reshape(3),
    )
    return cam


def stack_cameras(cameras) -> Camera:
    """Stack a sequence of single cameras into one :class:`Camera` with a leading axis (C, ...)."""
    cameras = list(cameras)
    if not cameras:
        raise InputError("cameras: need at least one camera")
    return Camera(
        *[np.stack([np.asarray(c[i]) for c in cameras]) for i in range(len(Camera._fields))]
    )


def unstack_cameras(cameras: Camera) -> list[Camera]:
    """Split a stacked :class:`Camera` (C, ...) into a list of C single cameras (NumPy arrays)."""
    n = np.asarray(cameras.fc).shape[0]
    return [Camera(*[np.asarray(f)[i] for f in cameras]) for i in range(n)]


def num_cameras(cameras: Camera) -> int:
    """Number of cameras in a stacked :class:`Camera` (1 for a single camera)."""
    fc = np.shape(cameras.fc)
    return 1 if len(fc) == 1 else fc[0]


# A point closer to the image plane than this (mm) is clamped there, so that points behind the
# camera project to finite (far away) pixels instead of NaN or a mirrored image.
_MIN_DEPTH_MM = 1.0


def to_camera_frame(camera: Camera, points: jax.Array) -> jax.Array:
    """World points (..., 3) mm to camera coordinates ``Xc = R X + T`` (..., 3)."""
    return jnp.einsum("ij,...j->...i", camera.R, points) + camera.T


def distort(camera: Camera, x: jax.Array) -> jax.Array:
    """Apply Bouguet's lens distortion to normalised image coordinates x (..., 2) -> (..., 2)."""
    k1, k2, p1, p2, k5 = (camera.kc[..., i] for i in range(5))
    x1, x2 = x[..., 0], x[..., 1]
    r2 = x1 * x1 + x2 * x2
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k5))
    dx1 = 2.0 * p1 * x1 * x2 + p2 * (r2 + 2.0 * x1 * x1)
    dx2 = p1 * (r2 + 2.0 * x2 * x2) + 2.0 * p2 * x1 * x2
    return jnp.stack([radial * x1 + dx1, radial * x2 + dx2], axis=-1)


def project(camera: Camera, points: jax.Array) -> jax.Array:
    """Project world points into one camera (Bouguet ``project_points2``).

    Args:
      camera: a single :class:`Camera` (vmap over a stacked one for several cameras).
      points: (..., 3) world points in mm.

    Returns:
      (..., 2) pixel coordinates (u, v), 0-based, (0, 0) = centre of the top-left pixel.
    """
    xc = to_camera_frame(camera, points)
    z = jnp.maximum(xc[..., 2], _MIN_DEPTH_MM)
    x = xc[..., :2] / z[..., None]
    xd = distort(camera, x)
    u = camera.fc[0] * (xd[..., 0] + camera.alpha_c * xd[..., 1]) + camera.cc[0]
    v = camera.fc[1] * xd[..., 1] + camera.cc[1]
    return jnp.stack([u, v], axis=-1)


def depth(camera: Camera, points: jax.Array) -> jax.Array:
    """Depth ``Z_c`` (mm) of world points (..., 3) in one camera -> (...,)."""
    return to_camera_frame(camera, points)[..., 2]


def project_all(cameras: Camera, points: jax.Array) -> jax.Array:
    """Project the same world points (..., 3) into every camera of a stack -> (C, ..., 2)."""
    return jax.vmap(project, in_axes=(0, None))(cameras, points)


def camera_centre(camera: Camera) -> np.ndarray:
    """Optical centre in world coordinates, ``-R^T T`` (mm), (3,) (NumPy, single camera)."""
    R = np.asarray(camera.R)
    return -R.T @ np.asarray(camera.T)


def intrinsic_matrix(camera: Camera) -> np.ndarray:
    """The 3x3 matrix K of one camera, with the skew ``alpha_c * fc1`` in K[0, 1]."""
    fc, cc, a = np.asarray(camera.fc), np.asarray(camera.cc), float(camera.alpha_c)
    return np.array([[fc[0], a * fc[0], cc[0]], [0.0, fc[1], cc[1]], [0.0, 0.0, 1.0]])


# ----------------------------------------------------------------------------- .cal files


#: Bounds of a plausible calibration: focal lengths and principal point (px), skew, distortion
#: coefficients and translation (mm). Real cameras are orders of magnitude inside them; beyond
#: them projections overflow float32 in the likelihood.
MAX_FOCAL_PX = 1e6
MAX_PRINCIPAL_PX = 1e6
MAX_SKEW = 10.0
MAX_DISTORTION = 1e3
MAX_TRANSLATION_MM = 1e7
#: A ``.cal`` file is 22 numbers; anything much larger is not one.
MAX_CAL_BYTES = 64 * 1024


def check_cal_values(values, where: str) -> np.ndarray:
    """Check the 22 numbers of a HumanEva ``.cal`` file (``fc cc alpha_c kc R T``).

    Raises:
      InputError: not 22 finite numbers, R not a rotation, a focal length not positive, or a
        value beyond the bounds above.
    """
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    if values.size != 22:
        raise InputError(f"{where}: a HumanEva .cal file has 22 numbers, found {values.size}")
    if not np.all(np.isfinite(values)):
        raise InputError(f"{where}: calibration holds NaN or inf")
    R = values[10:19].reshape(3, 3)
    if (
        np.any(np.abs(R) > 1.001)
        or not np.allclose(R @ R.T, np.eye(3), atol=1e-4)
        or (np.linalg.det(R) < 0)
    ):
        raise InputError(f"{where}: the 9 numbers of R are not a rotation matrix")
    if values[0] <= 0 or values[1] <= 0:
        raise InputError(f"{where}: focal lengths must be positive, got {values[:2]}")
    for name, part, bound in (
        ("focal lengths", values[0:2], MAX_FOCAL_PX),
        ("principal point", values[2:4], MAX_PRINCIPAL_PX),
        ("skew alpha_c", values[4:5], MAX_SKEW),
        ("distortion kc", values[5:10], MAX_DISTORTION),
        ("translation T", values[19:22], MAX_TRANSLATION_MM),
    ):
        if np.any(np.abs(part) > bound):
            raise InputError(f"{where}: {name} {part} beyond +-{bound:g}")
    return values


def read_cal(path: str | os.PathLike, dtype=np.float64) -> Camera:
    """Read a HumanEva ``.cal`` file (22 numbers: fc 2, cc 2, alpha_c, kc 5, R 9 row-major, T 3).

    Raises:
      InputError: unreadable or not a file, larger than :data:`MAX_CAL_BYTES`, or what
        :func:`check_cal_values` refuses.
    """
    path = Path(path)
    try:
        if path.is_dir():
            raise InputError(f"{path}: cannot read calibration file (a folder)")
        if path.exists() and not path.is_file():  # a device or a pipe: never read to its end
            raise InputError(f"{path}: cannot read calibration file (not a regular file)")
        if path.exists() and path.stat().st_size > MAX_CAL_BYTES:
            raise InputError(f"{path}: not a .cal file (larger than {MAX_CAL_BYTES} bytes)")
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as err:
        reason = getattr(err, "strerror", None) or err
        raise InputError(f"{path}: cannot read calibration file ({reason})") from None
    try:
        values = np.array([float(tok) for tok in text.split()], dtype=np.float64)
    except ValueError as err:
        raise InputError(f"{path}: calibration file holds a non-number ({err})") from None
    values = check_cal_values(values, str(path))
    R = values[10:19].reshape(3, 3)
    return make_camera(values[0:2], values[2:4], values[4], values[5:10], R, values[19:22], dtype)


def _cal_values(camera: Camera) -> np.ndarray:
    return np.concatenate(
        [
            np.asarray(camera.fc, np.float64).reshape(2),
            np.asarray(camera.cc, np.float64).reshape(2),
            np.asarray(camera.alpha_c, np.float64).reshape(1),
            np.asarray(camera.kc, np.float64).reshape(5),
            np.asarray(camera.R, np.float64).reshape(9),  # row-major, as WriteSpicaCalib.m
            np.asarray(camera.T, np.float64).reshape(3),
        ]
    )


def format_cal(camera: Camera) -> str:
    """The text of a ``.cal`` file for one camera: one number per line, full precision."""
    return "".join(f"{v:.17g}\n" for v in _cal_values(camera))


def write_cal(path: str | os.PathLike, camera: Camera) -> None:
    """Write one camera as a HumanEva ``.cal`` file (atomically).

    Raises:
      InputError: a camera :func:`read_cal` would refuse (NaN, not a rotation, ...): nothing is
        written.
    """
    check_cal_values(_cal_values(camera), f"{path}: camera")
    with atomic_file(path) as tmp:
        tmp.write_text(format_cal(camera))


# ----------------------------------------------------------------------------- default rig


def look_at(centre, target, up=(0.0, 0.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera (R, T) of a camera at ``centre`` looking at ``target`` (mm), image v down.

    The camera axes are x = right, y = down (image v), z = forward (optical axis).
    """
    centre = np.asarray(centre, np.float64)
    z = np.asarray(target, np.float64) - centre
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, np.float64))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ centre


#: Default rig: (name, azimuth of the camera around the capture-area centre in degrees,
#: horizontal distance from the centre in mm, height in mm). HumanEva-I's colour cameras C1-C3
#: stand outside a roughly 3 m x 3 m capture area, about 5-6 m from its centre, at 1.5-2 m
#: height, on three sides; these values copy that placement, not the exact calibrations.
DEFAULT_RIG_LAYOUT = (
    ("C1", -40.0, 5600.0, 1750.0),
    ("C2", 50.0, 5300.0, 1650.0),
    ("C3", 160.0, 5900.0, 1900.0),
)


def default_rig(
    width: int = DEFAULT_WIDTH,
    height: int = DEFAULT_HEIGHT,
    focal: float = 600.0,
    target=(0.0, 0.0, 1000.0),
    kc=(-0.12, 0.08, 4e-4, -3e-4, 0.0),
    dtype=np.float64,
) -> tuple[list[str], Camera]:
    """Three cameras placed like HumanEva-I C1-C3 around a 3 m x 3 m capture area.

    All look at ``target`` (the area's centre at 1 m height), 640 x 480 pixels, focal ``focal``
    pixels (a 56 degree horizontal field of view), zero skew, the principal point slightly off
    the image centre and a mild barrel distortion, like real calibrations. Another image size
    gives the same views (focal length and principal point scaled with the width/height).

    Returns:
      (names, cameras): names ["C1", "C2", "C3"] and the stacked :class:`Camera` (3, ...).
    """
    names, cams = [], []
    sx, sy = width / DEFAULT_WIDTH, height / DEFAULT_HEIGHT
    for i, (name, az, dist, h) in enumerate(DEFAULT_RIG_LAYOUT):
        a = np.deg2rad(az)
        centre = np.array([dist * np.cos(a), dist * np.sin(a), h])
        R, T = look_at(centre, target)
        cc = (width / 2.0 - 0.5 + 3.0 * (i - 1) * sx, height / 2.0 - 0.5 - 2.0 * (i - 1) * sy)
        f = focal * sx
        cams.append(make_camera((f, f * 1.002), cc, 0.0, kc, R, T, dtype))
        names.append(name)
    return names, stack_cameras(cams)
