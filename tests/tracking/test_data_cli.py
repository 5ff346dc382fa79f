"""``gcmfa data list`` / ``gcmfa data export``, including the bad-input cases."""

import json

import numpy as np
import pytest

from gcmfa.cli import main
from gcmfa.tracking.mocap import datasets
from gcmfa.tracking.mocap.skeleton import MARKER_NAMES, POSE_DIM, POSE_DIM_HEADING

ROOT = datasets.data_root()
MB = ROOT / "cmu_bvh_mb_subject143/143_01.bvh"


def _export(tmp_path, *args):
    out = tmp_path / "out.npz"
    rc = main(["data", "export", *map(str, args), "--out", str(out), "--json"])
    return rc, out


def test_export_file_and_action(tmp_path, capsys):
    rc, out = _export(tmp_path, MB)
    assert rc == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    with np.load(out, allow_pickle=False) as z:
        n = z["pose"].shape[0]
        assert z["pose"].shape == (n, POSE_DIM) and n == summary["frames"] == 100
        assert z["markers"].shape == (n, 15, 3) and z["pelvis"].shape == (n, 3)
        assert tuple(z["marker_names"]) == MARKER_NAMES
        layout = json.loads(str(z["pose_layout"]))
        assert layout[-1]["stop"] == POSE_DIM
        assert z["clip_index"].shape == (n,) and z["fps"].tolist() == [60.0]
        assert z["skeleton_body_offsets"].shape == (1, 15, 3)
    rc = main(["data", "export", "box", "--split", "train", "--heading-in-pose",
               "--out", str(tmp_path / "box.npz")])  # fmt: skip
    assert rc == 0
    with np.load(tmp_path / "box.npz", allow_pickle=False) as z:
        assert z["pose"].shape == (650, POSE_DIM_HEADING) and bool(z["heading_in_pose"])
        assert np.all(np.isfinite(z["pose"]))


def test_export_amc_needs_asf(tmp_path, capsys):
    amc = ROOT / "cmu_asf_amc_subject02/02_01.amc"
    rc, out = _export(tmp_path, amc)
    err = capsys.readouterr().err.strip()
    assert rc == 2 and not out.exists() and "--asf" in err and len(err.splitlines()) == 1
    rc, out = _export(tmp_path, amc, "--asf", ROOT / "cmu_asf_amc_subject02/02.asf")
    assert rc == 0 and out.exists()


def _bad_bvh(tmp_path, kind):
    text = MB.read_text()
    head, _, motion = text.partition("MOTION")
    lines = motion.strip().splitlines()
    if kind == "truncated":
        body = text[: int(len(text) * 0.7)]
    elif kind == "channels":
        lines[5] = " ".join(lines[5].split()[:-3])
        body = head + "MOTION\n" + "\n".join(lines) + "\n"
    elif kind == "joint":
        body = text.replace("LowerBack", "Waist")
    elif kind == "nan":
        vals = lines[7].split()
        vals[10] = "nan"
        lines[7] = " ".join(vals)
        body = head + "MOTION\n" + "\n".join(lines) + "\n"
    path = tmp_path / f"{kind}.bvh"
    path.write_text(body)
    return path


@pytest.mark.parametrize(
    "kind, phrase",
    [
        ("truncated", "truncated"),
        ("channels", "channels"),
        ("joint", "joint"),
        ("nan", "NaN"),
    ],  # fmt: skip
)
def test_bad_bvh_gives_one_error_line_and_no_file(tmp_path, capsys, kind, phrase):
    rc, out = _export(tmp_path, _bad_bvh(tmp_path, kind))
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and phrase in err, err
    assert not out.exists() and list(tmp_path.glob(".out.npz*")) == []


def test_bad_amc_and_missing_asf(tmp_path, capsys):
    amc = tmp_path / "x.amc"
    amc.write_text(":FULLY-SPECIFIED\n:DEGREES\n1\nroot 0 0 0 0 0 0\nwing 1 2 3\n")
    rc, out = _export(tmp_path, amc, "--asf", ROOT / "cmu_asf_amc_subject02/02.asf")
    assert rc == 2 and not out.exists() and "unknown joint 'wing'" in capsys.readouterr().err
    rc, out = _export(tmp_path, amc, "--asf", tmp_path / "missing.asf")
    assert rc == 2 and not out.exists() and "missing.asf" in capsys.readouterr().err


def test_data_list_json(capsys):
    assert main(["data", "list", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(doc["actions"]) == set(datasets.ACTIONS)
    box = doc["actions"]["box"]
    assert box["train"]["frames"] == 650 and len(box["test"]["clips"]) == 2
