"""Bouguet/HumanEva camera: projection vs hand-computed values and OpenCV, .cal files, the rig."""

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gcmfa.errors import InputError
from gcmfa.tracking.observe import camera as cm

jax.config.update("jax_enable_x64", True)


def _rot(ax, ay, az):
    cx, sx, cy, sy, cz, sz = np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay), np.cos(az), np.sin(az)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


@pytest.fixture(scope="module")
def distorted_camera():
    return cm.make_camera(
        fc=(812.3, 805.9),
        cc=(322.1, 241.7),
        alpha_c=0.0,
        kc=(-0.21, 0.12, 1.5e-3, -8e-4, 0.03),
        R=_rot(0.3, -0.4, 2.0),
        T=(120.0, -340.0, 4200.0),
    )


def test_project_hand_computed():
    """Pinhole with skew, radial k1 and tangential p1: the numbers of project_points2 by hand."""
    cam = cm.make_camera(
        fc=(1000.0, 900.0),
        cc=(320.0, 240.0),
        alpha_c=0.01,
        kc=(0.1, 0.0, 0.01, 0.0, 0.0),
        R=np.eye(3),
        T=(0.0, 0.0, 1000.0),
    )
    X = np.array([200.0, -100.0, 1000.0])  # Xc = (200, -100, 2000) -> x = (0.1, -0.05)
    x1, x2 = 0.1, -0.05
    r2 = x1**2 + x2**2  # 0.0125
    radial = 1 + 0.1 * r2  # 1.00125
    xd1 = radial * x1 + 2 * 0.01 * x1 * x2  # p1 term
    xd2 = radial * x2 + 0.01 * (r2 + 2 * x2**2)
    u = 1000.0 * (xd1 + 0.01 * xd2) + 320.0
    v = 900.0 * xd2 + 240.0
    np.testing.assert_allclose(np.asarray(cm.project(cam, jnp.asarray(X))), [u, v], atol=1e-9)
    # the literal values: xd = (0.100025, -0.0498875); u = 1000 (xd1 + 0.01 xd2) + 320
    assert abs(u - 419.526125) < 1e-9 and abs(v - 195.10125) < 1e-9


def test_project_matches_opencv(distorted_camera):
    """OpenCV's (k1, k2, p1, p2, k3) is Bouguet's kc in the same order; zero skew."""
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1500, 1500, (500, 3)) + np.array([0, 0, 0.0])
    cam = distorted_camera
    xc = pts @ np.asarray(cam.R).T + np.asarray(cam.T)
    pts = pts[xc[:, 2] > 500]
    ours = np.asarray(cm.project(cam, jnp.asarray(pts)))
    rvec, _ = cv2.Rodrigues(np.asarray(cam.R))
    ref, _ = cv2.projectPoints(
        pts.reshape(-1, 1, 3),
        rvec,
        np.asarray(cam.T),
        cm.intrinsic_matrix(cam),
        np.asarray(cam.kc),
    )
    err = np.abs(ours - ref.reshape(-1, 2)).max()
    assert err < 1e-6, err


def test_skew_is_alpha_times_fc1():
    cam = cm.make_camera((500.0, 500.0), (0.0, 0.0), 0.1, np.zeros(5), np.eye(3), (0, 0, 0))
    uv = np.asarray(cm.project(cam, jnp.array([0.0, 1.0, 1.0])))  # x = (0, 1)
    np.testing.assert_allclose(uv, [0.1 * 500.0, 500.0])  # not 0.1 (the Elie96Ch bug)


def test_vmap_over_cameras_and_batches():
    names, cams = cm.default_rig()
    pts = jnp.zeros((4, 7, 3)) + jnp.array([0.0, 0.0, 1000.0])
    uv = cm.project_all(cams, pts)
    assert uv.shape == (3, 4, 7, 2)
    # every camera looks at (0, 0, 1000): it projects near the principal point
    for c in range(3):
        np.testing.assert_allclose(np.asarray(uv[c, 0, 0]), np.asarray(cams.cc[c]), atol=1e-6)


def test_cal_round_trip(tmp_path, distorted_camera):
    path = tmp_path / "C1.cal"
    cm.write_cal(path, distorted_camera)
    assert len(path.read_text().split()) == 22
    back = cm.read_cal(path)
    for a, b in zip(back, distorted_camera, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_cal_order_matches_humaneva(tmp_path):
    """fc, cc, alpha_c, kc, R row-major, T: a file written by hand reads back field by field."""
    R = _rot(0.1, 0.2, 0.3)
    nums = [1.0e3, 1.1e3, 310.0, 250.0, 0.0, -0.2, 0.1, 0.001, 0.002, 0.0, *R.reshape(-1), 5, 6, 7]
    path = tmp_path / "x.cal"
    path.write_text(" \n".join(f"{v:f}" for v in nums) + " \n")
    cam = cm.read_cal(path)
    np.testing.assert_allclose(cam.fc, [1000, 1100])
    np.testing.assert_allclose(cam.cc, [310, 250])
    np.testing.assert_allclose(cam.kc, [-0.2, 0.1, 0.001, 0.002, 0.0])
    np.testing.assert_allclose(cam.R, R, atol=1e-6)
    np.testing.assert_allclose(cam.T, [5, 6, 7])


@pytest.mark.parametrize(
    "text, match",
    [
        ("1 2 3", "22 numbers"),
        ("1 " * 21 + "x", "non-number"),
        ("800 800 320 240 0 0 0 0 0 0 " + "1 0 0 0 1 0 0 0 1 " + "0 0 nan", "NaN"),
        ("800 800 320 240 0 0 0 0 0 0 " + "2 0 0 0 1 0 0 0 1 " + "0 0 0", "rotation"),
        ("-800 800 320 240 0 0 0 0 0 0 " + "1 0 0 0 1 0 0 0 1 " + "0 0 0", "focal"),
    ],
)
def test_malformed_cal(tmp_path, text, match):
    path = tmp_path / "bad.cal"
    path.write_text(text)
    with pytest.raises(InputError, match=match):
        cm.read_cal(path)


def test_unreadable_cal(tmp_path):
    with pytest.raises(InputError, match="cannot read"):
        cm.read_cal(tmp_path / "missing.cal")
    (tmp_path / "bin.cal").write_bytes(b"\xff\xfe\x00\x01")
    with pytest.raises(InputError):
        cm.read_cal(tmp_path / "bin.cal")


def test_default_rig_sees_the_capture_area():
    """A 1.8 m tall subject anywhere in the 3 m x 3 m area is fully inside all three images."""
    names, cams = cm.default_rig()
    assert names == ["C1", "C2", "C3"]
    xs = np.linspace(-1500, 1500, 5)
    corners = np.array([[x, y, z] for x in xs for y in xs for z in (0.0, 1800.0)])
    uv = np.asarray(cm.project_all(cams, jnp.asarray(corners)))
    assert np.all(uv[..., 0] > 0) and np.all(uv[..., 0] < cm.DEFAULT_WIDTH - 1)
    assert np.all(uv[..., 1] > 0) and np.all(uv[..., 1] < cm.DEFAULT_HEIGHT - 1)
    # the cameras stand outside the area, roughly 5-6 m from its centre
    for cam in cm.unstack_cameras(cams):
        d = np.linalg.norm(cm.camera_centre(cam)[:2])
        assert 4500 < d < 6500


def test_default_rig_same_views_at_any_size():
    """Half the image size: every point projects to half its pixel coordinates (pixel centres)."""
    _, full = cm.default_rig()
    _, half = cm.default_rig(320, 240)
    pts = jnp.asarray(np.random.default_rng(1).uniform(-1000, 1000, (50, 3)) + [0, 0, 1000])
    a = np.asarray(cm.project_all(full, pts))
    b = np.asarray(cm.project_all(half, pts))
    np.testing.assert_allclose((a + 0.5) / 2 - 0.5, b, atol=1e-9)


@pytest.mark.parametrize(
    "index, value, match",
    [
        (0, "1e300", "focal lengths"),
        (2, "-1e12", "principal point"),
        (4, "1e5", "skew"),
        (5, "1e300", "distortion"),
        (21, "1e300", "translation"),
    ],
)
def test_cal_values_beyond_any_camera_are_refused(tmp_path, index, value, match):
    """Finite but absurd calibrations project to inf/NaN in float32; refused when read."""
    nums = ["800", "800", "320", "240", "0", "0", "0", "0", "0", "0"]
    nums += ["1", "0", "0", "0", "1", "0", "0", "0", "1", "0", "0", "4000"]
    nums[index] = value
    path = tmp_path / "big.cal"
    path.write_text("\n".join(nums))
    with pytest.raises(InputError, match=match):
        cm.read_cal(path)


def test_cal_device_folder_or_huge_file_is_refused(tmp_path):
    (tmp_path / "zero.cal").symlink_to("/dev/zero")  # would never end if read
    with pytest.raises(InputError, match="not a regular file"):
        cm.read_cal(tmp_path / "zero.cal")
    (tmp_path / "dir.cal").mkdir()
    with pytest.raises(InputError, match="a folder"):
        cm.read_cal(tmp_path / "dir.cal")
    (tmp_path / "huge.cal").write_text("0 " * 100_000)
    with pytest.raises(InputError, match="larger than"):
        cm.read_cal(tmp_path / "huge.cal")


def test_write_cal_refuses_a_camera_it_could_not_read_back(tmp_path, distorted_camera):
    for bad in (
        distorted_camera._replace(fc=np.array([np.nan, 800.0])),
        distorted_camera._replace(R=2 * np.asarray(distorted_camera.R)),
    ):
        with pytest.raises(InputError):
            cm.write_cal(tmp_path / "C1.cal", bad)
    assert not any(tmp_path.iterdir())
