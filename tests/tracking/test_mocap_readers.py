"""Readers and the conversion to the shared skeleton: our FK reproduces each source's own FK."""

import json

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from gcmfa.errors import InputError  # noqa: E402
from gcmfa.tracking.mocap import asfamc, bvh, datasets, poses  # noqa: E402
from gcmfa.tracking.mocap import kinematics as K  # noqa: E402
from gcmfa.tracking.mocap import skeleton as S  # noqa: E402

ROOT = datasets.data_root()
# one short clip per source format (native rate, so every source frame is checked)
CLIPS = {
    "bvh_daz": ("cmu_bvh_daz_subset/09/09_03.bvh", None),
    "bvh_mb": ("cmu_bvh_mb_subject143/143_01.bvh", None),
    "asf_hdm05": (
        "hdm05_cut_subset/rotateArmsBothBackward1Reps/HDM_tr_rotateArmsBothBackward1Reps_016_120.amc",
        "hdm05_cut_subset/asf/HDM_tr.asf",
    ),
    "asf_cmu": ("cmu_asf_amc_subject02/02_01.amc", "cmu_asf_amc_subject02/02.asf"),
    "deepmimic": ("deepmimic_pybullet/humanoid3d_punch.txt", None),
}
LIMBS = ("l_upper_arm", "l_forearm", "r_upper_arm", "r_forearm", "l_thigh", "l_shin",
         "r_thigh", "r_shin")  # fmt: skip

_fk_batch = jax.jit(jax.vmap(K.forward_kinematics, in_axes=(0, 0, 0, None)))
_PAD = 512  # one compiled shape for all clips up to this length


def _fk(pose, heading, pelvis, sk):
    """Our FK over a clip, padded to a multiple of _PAD frames (fewer recompilations)."""
    T = pose.shape[0]
    n = -(-T // _PAD) * _PAD

    def pad(a):
        return np.concatenate([a, np.repeat(a[-1:], n - T, axis=0)], axis=0)

    return np.asarray(_fk_batch(pad(pose), pad(heading), pad(pelvis), sk))[:T]


@pytest.fixture(scope="module", params=sorted(CLIPS))
def converted(request):
    path, asf = CLIPS[request.param]
    m = poses.load_file(ROOT / path, asf=None if asf is None else ROOT / asf, target_fps=None)
    sk = S.Skeleton(*[jnp.asarray(a, jnp.float64) for a in m.skeleton])
    joints = np.asarray(_fk(m.pose, m.heading, m.pelvis, sk))
    return request.param, m, joints


def test_our_fk_reproduces_the_source_fk_within_1mm(converted):
    name, m, joints = converted
    err = np.linalg.norm(joints[:, :15] - m.source_markers, axis=-1)
    assert err.max() < 1.0, f"{name}: max marker error {err.max():.4f} mm"
    assert np.all(np.isfinite(m.pose)) and m.pose.shape == (m.num_frames, S.POSE_DIM)


def test_bone_lengths_constant_over_time(converted):
    name, m, joints = converted
    for seg, (a, b) in zip(S.SEGMENT_NAMES, S.SEGMENTS, strict=True):
        if seg in LIMBS or seg == "pelvis":
            d_src = np.linalg.norm(m.source_markers[:, a] - m.source_markers[:, b], axis=-1)
            assert np.ptp(d_src) < 0.01, f"{name} {seg}: source length varies {np.ptp(d_src)}"
            assert 100 < d_src.mean() < 600, f"{name} {seg}: {d_src.mean():.0f} mm"


def test_standing_height_and_pelvis_height(converted):
    name, m, joints = converted
    rest = np.asarray(K.rest_joints(S.Skeleton(*[jnp.asarray(a) for a in m.skeleton])))
    feet = [S.JOINT_NAMES.index(n) for n in ("l_ankle", "r_ankle", "l_toe", "r_toe")]
    head = S.JOINT_NAMES.index("head")
    height = rest[head, 2] - rest[feet, 2].min()
    leg = rest[S.JOINT_NAMES.index("pelvis"), 2] - rest[feet, 2].min()
    if name == "bvh_mb":
        # Hahne's MotionBuilder release of subject 143 has a two-link spine and no neck
        # segment: its stature is short (about 1.3 m), its legs are not.
        assert 1.2e3 < height < 1.5e3 and 0.75e3 < leg < 1.0e3
    else:
        assert 1.5e3 < height < 1.9e3, f"{name}: standing height {height:.0f} mm"
        assert 0.8e3 < leg < 1.1e3
    # pelvis above the lowest foot point of the clip, while standing/walking
    ground = joints[:, feet, 2].min()
    pel = np.median(m.pelvis[:, 2] - ground)
    assert 0.6e3 < pel < 1.15e3, f"{name}: pelvis height {pel:.0f} mm"


def test_exp_maps_are_continuous_and_in_range(converted):
    name, m, _ = converted
    for entry, sl in S.POSE_LAYOUT:
        block = m.pose[:, sl]
        if sl.stop - sl.start == 3:
            # |r| <= pi except where the motion itself turns a joint past pi (HDM05 arm
            # circling turns the shoulder past pi from the T-pose): there continuity wins
            # (Grassia 1998) and the vector is the log map's flipped twin, never a jump
            norm = np.linalg.norm(block, axis=1)
            assert norm.max() < 2 * np.pi and np.mean(norm > np.pi) < 0.25, f"{name} {entry}"
            logged = K.matrix_to_exp_map(K.exp_map_to_matrix_np(block))
            flipped = block * (1 - 2 * np.pi / np.maximum(norm, 1e-12))[:, None]
            np.testing.assert_allclose(
                np.where((norm > np.pi)[:, None], flipped, block), logged, atol=1e-9
            )
        steps = np.abs(np.diff(block, axis=0)).max() if len(block) > 1 else 0.0
        assert steps < 1.5, f"{name} {entry}: jump of {steps:.2f} rad between frames"
    assert np.abs(np.diff(m.heading)).max() < 1.0


def test_resampling_keeps_duration():
    path = ROOT / "cmu_bvh_daz_subset/07/07_01.bvh"
    full = poses.load_file(path, target_fps=None)
    half = poses.resample(full, 60.0)
    assert half.fps == pytest.approx(full.fps / 2)
    dur_full = (full.num_frames - 1) / full.fps
    dur_half = (half.num_frames - 1) / half.fps
    assert abs(dur_full - dur_half) <= 1.0 / full.fps + 1e-9
    np.testing.assert_array_equal(half.pose, full.pose[::2])
    # 60 Hz clips are left alone; the BVH T-pose frame 0 is dropped (Daz: frames 0-4)
    mb = poses.load_file(ROOT / "cmu_bvh_mb_subject143/143_01.bvh", target_fps=60.0)
    raw = bvh.read_bvh(ROOT / "cmu_bvh_mb_subject143/143_01.bvh")
    assert mb.num_frames == raw.num_frames - 1 and round(mb.fps) == 60
    daz = bvh.read_bvh(path)
    assert full.num_frames == daz.num_frames - 5


def test_bvh_reader_reads_channels_and_frame_time():
    daz = bvh.read_bvh(ROOT / "cmu_bvh_daz_subset/07/07_01.bvh")
    assert daz.channels[0] == ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation",
                               "Xrotation")  # fmt: skip
    assert daz.channels[daz.index("abdomen")] == ("Zrotation", "Xrotation", "Yrotation")
    assert daz.values.shape == (daz.num_frames, 132)
    assert daz.frame_time == pytest.approx(1 / 120, rel=1e-5)
    mb = bvh.read_bvh(ROOT / "cmu_bvh_mb_subject143/143_23.bvh")
    assert mb.values.shape[1] == 96 and mb.frame_time == pytest.approx(1 / 120, rel=1e-4)
    assert bvh.read_bvh(ROOT / "cmu_bvh_mb_subject143/143_20.bvh").frame_time == pytest.approx(
        1 / 60, rel=1e-4
    )


def test_asf_units_and_crlf(tmp_path):
    cmu = asfamc.read_asf(ROOT / "cmu_asf_amc_subject02/02.asf")  # CRLF file
    assert b"\r\n" in (ROOT / "cmu_asf_amc_subject02/02.asf").read_bytes()
    assert cmu.unit_mm == pytest.approx(25.4 / 0.45)
    assert "lowerback" in cmu.bone_names and cmu.dofs[cmu.index("rtibia")] == ("rx",)
    # the same HDM05 file with LF and with CRLF endings parses identically
    src = ROOT / "hdm05_cut_subset/throwBasketball/HDM_tr_throwBasketball_013_120.amc"
    sk = asfamc.read_asf(ROOT / "hdm05_cut_subset/asf/HDM_tr.asf")
    crlf = tmp_path / src.name
    crlf.write_bytes(src.read_bytes().replace(b"\r\n", b"\n").replace(b"\n", b"\r\n"))
    a, b = asfamc.read_amc(src, sk), asfamc.read_amc(crlf, sk)
    assert a.fps == 120 and a.num_frames > 100
    for k in a.values:
        np.testing.assert_array_equal(a.values[k], b.values[k])


def test_reader_errors(tmp_path):
    text = (ROOT / "cmu_bvh_mb_subject143/143_01.bvh").read_text()
    cut = tmp_path / "cut.bvh"
    cut.write_text(text[: len(text) // 2])
    with pytest.raises(InputError, match="truncated"):
        bvh.read_bvh(cut)
    amc = tmp_path / "bad.amc"
    amc.write_text(":FULLY-SPECIFIED\n:DEGREES\n1\nroot 0 0 0 0 0 0\nnosuchbone 1 2 3\n")
    sk = asfamc.read_asf(ROOT / "cmu_asf_amc_subject02/02.asf")
    with pytest.raises(InputError, match="unknown joint 'nosuchbone'"):
        asfamc.read_amc(amc, sk)


def test_daz_09_10_is_corrupt_and_left_out():
    m = poses.load_file(ROOT / "cmu_bvh_daz_subset/09/09_10.bvh", target_fps=None)
    # the legs are splayed sideways: ankles about 1.8 m apart (a clean run: about 0.6 m)
    ankles = np.linalg.norm(m.source_markers[:, 10] - m.source_markers[:, 13], axis=-1)
    assert np.median(ankles) > 1.2e3
    assert "cmu_daz/09_10" not in datasets.all_clips()


@pytest.mark.slow
@pytest.mark.parametrize("clip_id", sorted(datasets.all_clips()))
def test_every_clip_fk_exact_and_plausible(clip_id):
    m = datasets.load_clip(clip_id, target_fps=None)
    sk = S.Skeleton(*[jnp.asarray(a, jnp.float64) for a in m.skeleton])
    joints = np.asarray(_fk(m.pose, m.heading, m.pelvis, sk))
    assert np.linalg.norm(joints[:, :15] - m.source_markers, axis=-1).max() < 1.0
    ankles = m.source_markers[:, [10, 13], 2]
    pel = np.median(m.pelvis[:, 2] - ankles.min())
    assert 0.6e3 < pel < 1.15e3, f"pelvis {pel:.0f} mm above the lowest ankle"
    # the conversion adds no jumps: a large step of an exp-map is a large step of the rotation
    # itself (HDM05 has a few one-frame humerus twist flips when the elbow is straight, e.g.
    # HDM_mm_throwBasketball_010 frame 185: rhumerus rz -86 -> -242 degrees)
    for _, sl in S.POSE_LAYOUT:
        if sl.stop - sl.start != 3:
            continue
        r = m.pose[:, sl]
        step = np.linalg.norm(np.diff(r, axis=0), axis=1)
        R = K.exp_map_to_matrix_np(r)
        geo = np.linalg.norm(K.matrix_to_exp_map(np.einsum("tba,tbc->tac", R[:-1], R[1:])), axis=1)
        # near |r| = 2 pi the exp-map chart itself is singular (full arm circles in HDM05
        # rotateArms drive the shoulder there): coordinates move faster than the rotation, by
        # up to (|r|/2) / sin(|r|/2), which exceeds 2 beyond |r| = 1.21 pi
        singular = np.linalg.norm(r, axis=1) > 1.21 * np.pi
        near = singular[1:] | singular[:-1]
        # a one-frame rotation jump of >= 1 rad (HDM05 humerus twist flips) restarts the chart
        glitch = geo >= 1.0
        assert np.all((step < 1.0) | (geo > 0.5 * step) | near | glitch), clip_id


# --- hostile files (issue 17): one InputError naming the file and the problem ---------------
MB_BVH = ROOT / "cmu_bvh_mb_subject143/143_01.bvh"
CMU_ASF = ROOT / "cmu_asf_amc_subject02/02.asf"
CMU_AMC = ROOT / "cmu_asf_amc_subject02/02_01.amc"
DM_CLIP = ROOT / "deepmimic_pybullet/humanoid3d_walk.txt"


def _doctored(tmp_path, src, name, edit):
    """A copy of ``src`` (latin-1, LF line endings) with ``edit(text) -> text`` applied."""
    text = src.read_bytes().decode("latin-1").replace("\r\n", "\n")
    new = edit(text)
    assert new != text, "the edit changed nothing"
    out = tmp_path / name
    out.write_bytes(new.encode("latin-1"))
    return out


def _bvh_frames(text, n):
    """The BVH text with only its first ``n`` frames (and ``Frames: n``)."""
    head, _, motion = text.partition("MOTION")
    lines = [ln for ln in motion.splitlines() if ln.strip()]
    return head + f"MOTION\nFrames: {n}\n{lines[1]}\n" + "\n".join(lines[2 : 2 + n]) + "\n"


def _refused(path, match, asf=None):
    with pytest.raises(InputError, match=match) as err:
        poses.load_file(path, asf=asf, target_fps=None)
    msg = str(err.value)
    assert (str(path) in msg or str(asf) in msg) and "\n" not in msg
    return msg


@pytest.mark.parametrize(
    "inserted",
    [
        "End Site\n{\nOFFSET 0 0 0\n}\n",
        "OFFSET 0 0 0\n",
        "CHANNELS 3 Xrotation Yrotation Zrotation\n",
    ],
)
def test_bvh_keyword_before_root(tmp_path, inserted):
    bad = _doctored(tmp_path, MB_BVH, "early.bvh",
                    lambda t: t.replace("HIERARCHY\n", "HIERARCHY\n" + inserted, 1))  # fmt: skip
    _refused(bad, f"{inserted.split()[0]!r} before ROOT")


def test_bvh_channels_before_offset_and_negative_count(tmp_path):
    swap = _doctored(tmp_path, MB_BVH, "swap.bvh", lambda t: t.replace(
        "\tOFFSET 0.00000 0.00000 0.00000\n\tCHANNELS 6 Xposition Yposition Zposition Zrotation "
        "Yrotation Xrotation \n", "\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation "
        "Xrotation \n\tOFFSET 0.00000 0.00000 0.00000\n", 1))  # fmt: skip
    _refused(swap, "expected 'OFFSET' first in joint 'Hips', got 'CHANNELS'")
    # a negative count used to move the parser backwards: a hang
    neg = _doctored(tmp_path, MB_BVH, "neg.bvh",
                    lambda t: t.replace("CHANNELS 3", "CHANNELS -2", 1))  # fmt: skip
    _refused(neg, "bad CHANNELS count '-2' of joint 'LHipJoint'")


def test_bvh_with_one_usable_frame(tmp_path):
    # MotionBuilder release: frame 0 is the T-pose, so 2 frames leave 1
    bad = _doctored(tmp_path, MB_BVH, "one.bvh", lambda t: _bvh_frames(t, 2))
    _refused(bad, "1 usable frame .*frame 0 dropped.*at least 2")
    ok = _doctored(tmp_path, MB_BVH, "two.bvh", lambda t: _bvh_frames(t, 3))
    m = poses.load_file(ok, target_fps=60.0)
    assert m.num_frames == 2 and np.all(np.isfinite(m.pose))


def test_bvh_frames_count_must_match_the_frame_lines(tmp_path):
    bad = _doctored(tmp_path, MB_BVH, "more.bvh", lambda t: t.replace("Frames: 101", "Frames: 50"))
    _refused(bad, "header says 50 frames, found 101")


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda t: t.replace("length 0.45", "length abc"), ":units length: 'abc' is not a number"),
        (lambda t: t.replace("length 0.45", "length 0"), ":units length 0 is not in"),
        (lambda t: t.replace("length 0.45", "length -0.45"), ":units length -0.45 is not in"),
        (lambda t: t.replace("   axis XYZ", "   axis XXY", 1), ":root axis 'XXY' is not an order"),
        (lambda t: t.replace("   axis XYZ", "   axis XYQ", 1), ":root axis 'XYQ' is not an order"),
        (lambda t: t.replace("   axis XYZ", "   axis", 1), "':root axis': expected one axis order"),
        (lambda t: t.replace("order TX TY TZ RX RY RZ", "order TX TX TZ RX RY RZ"),
         "expected TX TY TZ RX RY RZ, each once"),
        (lambda t: t.replace("axis 0 0 20  XYZ", "axis 0 0 20", 1), "'axis' needs 4 value"),
        (lambda t: t.replace("axis 0 0 20  XYZ", "axis 0 0 20 XYY", 1),
         "bone 'lfemur' axis 'XYY' is not an order"),
    ],
)  # fmt: skip
def test_asf_units_and_axes(tmp_path, edit, match):
    bad = _doctored(tmp_path, CMU_ASF, "bad.asf", edit)
    _refused(CMU_AMC, match, asf=bad)


def test_asf_cyclic_hierarchy(tmp_path):
    # lfemur and ltibia each other's parent, cut off from the root: used to recurse forever
    cut = _doctored(tmp_path, CMU_ASF, "cycle.asf", lambda t: t.replace(
        "lhipjoint lfemur", "ltibia lfemur", 1))  # fmt: skip
    _refused(CMU_AMC, "cyclic hierarchy: bone 'l(femur|tibia)' is its own ancestor", asf=cut)
    root = _doctored(tmp_path, CMU_ASF, "root.asf", lambda t: t.replace(
        "lhipjoint lfemur", "lhipjoint lfemur root", 1))  # fmt: skip
    _refused(CMU_AMC, "cyclic :hierarchy: the root is a child of 'lhipjoint'", asf=root)


def test_asf_zero_length_limb(tmp_path):
    bad = _doctored(tmp_path, CMU_ASF, "zero.asf",
                    lambda t: t.replace("length 7.28717", "length 0", 1))  # fmt: skip
    _refused(CMU_AMC, "zero.asf: l_leg bone 'ltibia.start' -> 'ltibia.end' is 0 mm long", asf=bad)


def test_deepmimic_frame_holding_a_string(tmp_path):
    def edit(text):
        doc = json.loads(text)
        doc["Frames"][3][7] = "abc"
        return json.dumps(doc)

    bad = _doctored(tmp_path, DM_CLIP, "walk.txt", edit)
    (tmp_path / "humanoid.urdf").write_bytes(
        (ROOT / "deepmimic_pybullet/humanoid.urdf").read_bytes()
    )
    _refused(bad, "frame 3 value 7 is 'abc', not a number")


def test_exp_map_continuity_one_frame_and_a_jump_at_every_frame():
    np.testing.assert_array_equal(K.exp_map_continuity(np.full((1, 3), 0.5)), np.full((1, 3), 0.5))
    r = np.tile([[0.0, 0.0, 0.1], [0.0, 0.0, 3.0]], (20000, 1))  # used to take a loop per jump
    np.testing.assert_allclose(K.exp_map_continuity(r), r)
