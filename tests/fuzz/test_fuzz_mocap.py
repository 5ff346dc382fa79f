"""Hostile motion-capture files through ``gcmfa data export`` and ``gcmfa render``: one error line
naming the file, exit 2, nothing left behind, or (for a mutation that may leave a valid file) a
clean export whose poses and markers are finite.

The files are short copies of the real BVH (CMU Daz and MotionBuilder releases), ASF/AMC (CMU
subject 02, HDM05) and DeepMimic clips (with ``humanoid.urdf``) of ``data/``, written into a fresh
scratch folder per example and mutated there (``data/`` is never touched). Two kinds of mutation:

* invalid by construction (:func:`harness.refused`): a keyword before ROOT or out of order, a
  brace or keyword deleted, a truncated hierarchy or frame block, a NaN, infinite, huge or
  non-numeric number, a wrong ``Frames:`` count or frame time, a bad channel, a renamed or
  duplicated joint, a nesting bomb, too few frames, garbage tokens or bytes; an ASF ``:units
  length`` that is not a positive number, angles not in degrees, a root order or axis that is not
  a permutation, a cyclic hierarchy or a bone without a parent, a bad direction, dof or length,
  a zero-length limb, a broken begin/end block; an AMC line deleted, duplicated or renamed, a bad
  value; a DeepMimic frame holding a string, null, a list or a huge integer, frames of the wrong
  width, a bad frame time, a zero quaternion, a nesting bomb, truncated JSON; a URDF joint with a
  bad origin or axis, a missing joint, a huge file;
* random (:func:`harness.refused_or_done`): a line or token deleted, duplicated or swapped, a
  number replaced, bytes inserted, the file truncated anywhere.
"""

from __future__ import annotations

import functools
import json
import re
import tempfile
from pathlib import Path

import numpy as np
import pytest
from harness import PROFILES, profiles, refused, refused_or_done
from hypothesis import given
from hypothesis import strategies as st

from gcmfa.tracking.mocap.datasets import data_root

ROOT = data_root()
HDM_AMC = "hdm05_cut_subset/throwBasketball/HDM_tr_throwBasketball_013_120.amc"
#: name -> (motion file, skeleton file or None, frames kept)
BASES = {
    "daz": ("cmu_bvh_daz_subset/09/09_03.bvh", None, 12),
    "mb": ("cmu_bvh_mb_subject143/143_01.bvh", None, 8),
    "cmu_amc": ("cmu_asf_amc_subject02/02_01.amc", "cmu_asf_amc_subject02/02.asf", 8),
    "hdm_amc": (HDM_AMC, "hdm05_cut_subset/asf/HDM_tr.asf", 8),
    "dm": ("deepmimic_pybullet/humanoid3d_walk.txt", "deepmimic_pybullet/humanoid.urdf", 6),
}
#: the file names in the scratch folder
MOTION = {"daz": "motion.bvh", "mb": "motion.bvh", "cmu_amc": "motion.amc", "hdm_amc": "motion.amc",
          "dm": "clip.txt"}  # fmt: skip
SKELETON = {"cmu_amc": "skel.asf", "hdm_amc": "skel.asf", "dm": "humanoid.urdf"}
BVH_SKIP = {"daz": 5, "mb": 1}
_MOTION_WORD = re.compile(r"(?<!\S)MOTION(?!\S)")
#: values no reader may take as a number (the empty string deletes the token)
BAD_NUMBERS = ("nan", "NaN", "inf", "-inf", "Infinity", "1e300", "-2e6", "3e7", "abc", "0x1F",
               "1.2.3", "--1", "", "\x00", "1e", "\xff")  # fmt: skip
#: tokens that are neither a BVH keyword nor a number
GARBAGE = ("@@", "\x00", "\xff\xfe", "{{", "}}x", "OFFSETS", "Site2", "root", "nan!", "#", ";")


# ----------------------------------------------------------------------------- base files


def _trim_bvh(text: str, n: int) -> str:
    m = _MOTION_WORD.search(text)
    rest = text[m.end() :].split("\n")
    idx = [i for i, ln in enumerate(rest) if ln.strip()]
    rest[idx[0]] = re.sub(r"\d+", str(n), rest[idx[0]], count=1)
    return text[: m.end()] + "\n".join(rest[: idx[2]] + [rest[i] for i in idx[2 : 2 + n]]) + "\n"


def _trim_amc(text: str, n: int) -> str:
    lines = text.split("\n")
    numbers = [i for i, ln in enumerate(lines) if ln.strip().isdigit()]
    return "\n".join(lines[: numbers[n]]) + "\n"


def _dm_text(doc: dict) -> str:
    """A DeepMimic clip written like the originals: one frame per line."""
    frames = ",\n".join("[" + ", ".join(json.dumps(v) for v in f) + "]" for f in doc["Frames"])
    rest = "".join(f"{json.dumps(k)}: {json.dumps(v)},\n" for k, v in doc.items() if k != "Frames")
    return "{\n" + rest + '"Frames":\n[\n' + frames + "\n]\n}\n"


@functools.cache
def base(name: str) -> dict[str, str]:
    """The scratch file name -> text (latin-1) of a base case."""
    motion, skeleton, n = BASES[name]
    text = (ROOT / motion).read_bytes().decode("latin-1")
    if name in BVH_SKIP:
        text = _trim_bvh(text, n)
    elif name == "dm":
        doc = json.loads(text)
        text = _dm_text({"Loop": doc["Loop"], "Frames": doc["Frames"][:n]})
    else:
        text = _trim_amc(text, n)
    out = {MOTION[name]: text}
    if skeleton is not None:
        out[SKELETON[name]] = (ROOT / skeleton).read_bytes().decode("latin-1")
    return out


def scratch(tmp_path: Path, files: dict[str, str]) -> Path:
    """A fresh folder with ``files`` and a file of the user's own."""
    folder = Path(tempfile.mkdtemp(dir=tmp_path))
    for name, text in files.items():
        (folder / name).write_bytes(text.encode("latin-1"))
    (folder / "notes.txt").write_text("the user's own file")
    return folder


def export_argv(name: str) -> list[str]:
    argv = ["data", "export", MOTION[name], "--out", "x.npz"]
    return argv + (["--asf", "skel.asf"] if SKELETON.get(name) == "skel.asf" else [])


def render_argv(name: str) -> list[str]:
    argv = ["render", MOTION[name], "--frames", "0:2", "--out", "seq", "--width", "64"]
    return argv + ["--height", "48"] + (["--asf", "skel.asf"] if name.endswith("amc") else [])


def names_a_file(line: str, files) -> None:
    assert any(f in line for f in files), f"the message names no file: {line!r}"


def sane_export(folder: Path) -> None:
    """An exit-0 export: finite poses, markers, pelvis, heading, skeletons; at least 2 frames."""
    with np.load(folder / "x.npz", allow_pickle=False) as z:
        pose, markers = z["pose"], z["markers"]
        assert pose.ndim == 2 and pose.shape[0] >= 2 and markers.shape == (pose.shape[0], 15, 3)
        for key in ("pose", "markers", "pelvis", "heading", "skeleton_body_offsets",
                    "skeleton_hinge_axes", "skeleton_point_offsets"):  # fmt: skip
            assert np.all(np.isfinite(z[key])), f"non-finite {key} in a successful export"
        assert np.abs(markers).max() < 1e13  # mm: no overflow-sized garbage


# ----------------------------------------------------------------------------- text helpers


def _tokens(text: str, start: int = 0, stop: int | None = None) -> list[re.Match]:
    return list(re.compile(r"\S+").finditer(text, start, len(text) if stop is None else stop))


def _replace(text: str, m: re.Match, new: str) -> str:
    return text[: m.start()] + new + text[m.end() :]


def _pick(data, items, label):
    assert items, f"nothing to pick for {label}"
    return data.draw(st.sampled_from(items), label=label)


def _number_token(data) -> str:
    return data.draw(st.sampled_from(BAD_NUMBERS), label="bad number")


def _lines(text: str) -> list[str]:
    return text.split("\n")


# ----------------------------------------------------------------------------- BVH, invalid


def _hier_end(text: str) -> int:
    return _MOTION_WORD.search(text).start()


def bvh_cut_hierarchy(text, data):
    last_brace = text.rindex("}", 0, _hier_end(text))
    pos = data.draw(st.integers(len("HIERARCHY"), last_brace), label="cut at")
    return text[:pos] + "\n" + text[_hier_end(text) :]


def bvh_truncate_frames(text, data):
    last = _tokens(text, _hier_end(text))[-1].start()
    return text[: data.draw(st.integers(_hier_end(text), last - 1), label="cut at")]


def bvh_keyword_before_root(text, data):
    snippet = data.draw(st.sampled_from([
        "End Site\n{\nOFFSET 0 0 0\n}\n", "OFFSET 0 0 0\n", "CHANNELS 3 Xrotation Yrotation Zrotation\n",
        "JOINT extra\n{\nOFFSET 0 0 0\nCHANNELS 0\n}\n", "{\n", "}\n", "End Site\n", "MOTION\n",
    ]), label="snippet")  # fmt: skip
    return text.replace("HIERARCHY", "HIERARCHY\n" + snippet, 1)


def bvh_swap_offset_channels(text, data):
    pairs = list(re.finditer(r"^([ \t]*OFFSET[^\n]*)\n([ \t]*CHANNELS[^\n]*)$", text, re.M))
    m = _pick(data, pairs, "joint")
    return text[: m.start()] + m.group(2) + "\n" + m.group(1) + text[m.end() :]


def bvh_delete_structure(text, data):
    hier = _tokens(text, 0, _hier_end(text))
    braces = [m for m in hier if m.group() in ("{", "}")]
    lines = list(
        re.finditer(r"^[ \t]*(OFFSET|CHANNELS|End Site)[^\n]*\n", text[: _hier_end(text)], re.M)
    )
    m = _pick(data, braces + lines, "structure")
    return text[: m.start()] + text[m.end() :]


def bvh_bad_offset(text, data):
    lines = list(re.finditer(r"OFFSET[ \t]+(\S+)[ \t]+(\S+)[ \t]+(\S+)", text[: _hier_end(text)]))
    m = _pick(data, lines, "OFFSET")
    k = data.draw(st.integers(1, 3), label="coordinate")
    return text[: m.start(k)] + _number_token(data) + text[m.end(k) :]


def bvh_bad_frame_value(text, data):
    values = _tokens(text, text.index("\n", text.index("Frame Time", _hier_end(text))))
    m = _pick(data, values, "value")
    bad = data.draw(st.sampled_from(BAD_NUMBERS + ("1 2", "5@", "-")), label="bad value")
    return _replace(text, m, bad)


def bvh_bad_header(text, data):
    m = re.search(r"Frames:[ \t]*(\d+)", text)
    n = int(m.group(1))
    if data.draw(st.booleans(), label="Frames or Frame Time"):
        bad = data.draw(st.one_of(st.integers(-5, 3 * n).filter(lambda k: k != n).map(str),
                                  st.sampled_from(["abc", "1.5", "", "1e3", "nan"])),
                        label="Frames")  # fmt: skip
        return text[: m.start(1)] + bad + text[m.end(1) :]
    t = re.search(r"Frame Time:[ \t]*(\S+)", text)
    bad = data.draw(st.sampled_from(["0", "-0.0083", "nan", "inf", "abc", "1e-9", "5", ""]),
                    label="Frame Time")  # fmt: skip
    return text[: t.start(1)] + bad + text[t.end(1) :]


def bvh_bad_channels(text, data):
    lines = list(re.finditer(r"CHANNELS[ \t]+(\d+)((?:[ \t]+[XYZ](?:position|rotation))*)", text))
    m = _pick(data, lines, "CHANNELS")
    count, names = int(m.group(1)), m.group(2).split()
    how = data.draw(st.sampled_from(["count", "name", "repeat", "position"]), label="how")
    if how == "count":
        new = data.draw(st.sampled_from(["-2", "-1", "7", "99", "x", "1.5"])
                        | st.integers(0, 6).filter(lambda k: k != count).map(str))  # fmt: skip
        return text[: m.start(1)] + new + text[m.end(1) :]
    k = data.draw(st.integers(0, len(names) - 1), label="channel")
    if how == "name":
        names[k] = data.draw(st.sampled_from(["Wrotation", "Xrot", "xrotation", "X", "@"]))
    elif how == "repeat" and len(names) > 1:
        names[k] = names[(k + 1) % len(names)]
    elif m.start() == text.index("CHANNELS"):  # the root: repeat instead
        names[k] = names[(k + 1) % len(names)]
    else:
        names[k] = names[k][0] + "position"  # a position channel on a joint
    return text[: m.start(2)] + " " + " ".join(names) + text[m.end(2) :]


def bvh_rename_required(text, data):
    required = ("abdomen", "chest", "neck", "head", "lShldr", "lForeArm", "lHand", "rThigh",
                "rShin", "rFoot", "LowerBack", "Spine", "Spine1", "Neck", "Head", "LeftArm",
                "LeftForeArm", "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase")  # fmt: skip
    joints = [m for m in re.finditer(r"(ROOT|JOINT)[ \t]+(\S+)", text) if m.group(2) in required]
    m = _pick(data, joints, "joint")
    others = [j.group(1) for j in re.finditer(r"(?:ROOT|JOINT)[ \t]+(\S+)", text)]
    new = data.draw(st.sampled_from(["Foo", "ROOT", "{", "x" * 80] + others).filter(
        lambda s: s != m.group(2)), label="new name")  # fmt: skip
    return text[: m.start(2)] + new + text[m.end(2) :]


def bvh_bomb(text, data):
    first = re.search(r"CHANNELS[^\n]*\n", text)
    if data.draw(st.booleans(), label="deep or wide"):
        k = data.draw(st.integers(65, 300), label="depth")
        bomb = "".join(f"JOINT d{i}\n{{\nOFFSET 0 0 0\nCHANNELS 0\n" for i in range(k)) + "}\n" * k
    else:
        k = data.draw(st.integers(1030, 1500), label="width")
        bomb = "".join(f"JOINT w{i}\n{{\nOFFSET 0 0 0\nCHANNELS 0\n}}\n" for i in range(k))
    return text[: first.end()] + bomb + text[first.end() :]


def bvh_too_few_frames(text, data, skip):
    # at the native rate fewer than 2 usable frames, or fewer than 2 at 60 Hz (Daz: 120 Hz)
    limit = skip + (2 if skip == 5 else 1)
    return _trim_bvh(text, data.draw(st.integers(1, limit), label="frames"))


def bvh_garbage_token(text, data):
    hier = _tokens(text, 0, _hier_end(text))
    at = _pick(data, [m.end() for m in hier[1:]], "after token")
    return text[:at] + " " + data.draw(st.sampled_from(GARBAGE), label="garbage") + text[at:]


BVH_INVALID = {
    f.__name__: f
    for f in (
        bvh_cut_hierarchy,
        bvh_truncate_frames,
        bvh_keyword_before_root,
        bvh_swap_offset_channels,
        bvh_delete_structure,
        bvh_bad_offset,
        bvh_bad_frame_value,
        bvh_bad_header,
        bvh_bad_channels,
        bvh_rename_required,
        bvh_bomb,
        bvh_garbage_token,
    )  # fmt: skip
}


# ----------------------------------------------------------------------------- ASF / AMC, invalid


def _bone_blocks(text):
    """The ``begin`` .. ``end`` blocks of ``:bonedata`` (not the one of ``:hierarchy``)."""
    block = re.compile(r"^[ \t]*begin[ \t\r]*\n(.*?)^[ \t]*end[ \t\r]*$", re.M | re.S)
    return list(block.finditer(text, text.index(":bonedata"), text.index(":hierarchy")))


def _hierarchy_lines(text):
    h = text.index(":hierarchy")
    return [m for m in re.finditer(r"^[ \t]*(\S+)((?:[ \t]+\S+)+)[ \t\r]*$", text[h:], re.M)
            if m.group(1) not in ("begin", "end")], h  # fmt: skip


def asf_units(text, data):
    how = data.draw(st.sampled_from(["length", "angle"]), label="unit")
    if how == "length":
        bad = data.draw(st.sampled_from(["abc", "0", "-0.45", "nan", "inf", "1e9", "1e-9", "",
                                         "0.45 0.45"]), label="length")  # fmt: skip
        return re.sub(r"length 0\.45", f"length {bad}", text, count=1)
    return text.replace(
        "angle deg", data.draw(st.sampled_from(["angle rad", "angle", "angle grad"]))
    )


def asf_root_order(text, data):
    six = ["TX", "TY", "TZ", "RX", "RY", "RZ"]
    order = data.draw(st.lists(st.sampled_from(six + ["QX", "T", "rx1"]), max_size=8).filter(
        lambda o: sorted(p.upper() for p in o) != sorted(six)), label="order")  # fmt: skip
    return text.replace("order TX TY TZ RX RY RZ", " ".join(["order"] + order), 1)


def _bad_axis(data):
    return data.draw(st.text(alphabet="XYZxyzQ1", max_size=5).filter(
        lambda a: sorted(a.upper()) != ["X", "Y", "Z"]), label="axis order")  # fmt: skip


def asf_root_axis(text, data):
    root = text.index(":root")
    m = re.compile(r"axis[ \t]+XYZ").search(text, root)
    return text[: m.start()] + ("axis " + _bad_axis(data)).rstrip() + text[m.end() :]


def asf_bone_axis(text, data):
    axes = list(re.finditer(r"axis[ \t]+\S+[ \t]+\S+[ \t]+\S+[ \t]+(XYZ)", text))
    m = _pick(data, axes, "bone axis")
    return text[: m.start(1)] + _bad_axis(data) + text[m.end(1) :]


def asf_cycle(text, data):
    lines, h = _hierarchy_lines(text)
    parent = {c: ln.group(1) for ln in lines for c in ln.group(2).split()}
    children = {}
    for c, p in parent.items():
        children.setdefault(p, []).append(c)
    if data.draw(st.booleans(), label="root or subtree"):  # the root becomes somebody's child
        ln = _pick(data, lines, "line")
        return text[: h + ln.end(2)] + " root" + text[h + ln.end(2) :]
    bone = _pick(data, sorted(b for b in parent if b in children), "bone")  # a bone with children
    below, todo = [], [bone]
    while todo:
        b = todo.pop()
        below.append(b)
        todo += children.get(b, [])
    new_parent = _pick(data, sorted(below), "new parent")  # the bone itself or a descendant
    out = text[:h]
    for ln in _lines(text[h:]):
        parts = ln.split()
        if parts and parts[0] == parent[bone]:
            ln = "  " + " ".join(p for p in parts if p != bone)
        out += ln + "\n"
    return out.rstrip("\n").replace(
        ":hierarchy", f":hierarchy\n  begin\n    {new_parent} {bone}", 1
    )


def asf_orphan(text, data):
    lines, h = _hierarchy_lines(text)
    m = _pick(data, lines, "hierarchy line")
    return text[: h + m.start()] + text[h + m.end() :]


def asf_bad_bone_field(text, data):
    blocks = _bone_blocks(text)
    b = _pick(data, blocks, "bone")
    body = b.group(1)
    how = data.draw(st.sampled_from(["direction", "length", "dof", "name", "repeat"]), label="how")
    if how == "direction":
        new = data.draw(st.sampled_from(["0 0 0", "nan 0 1", "1 0", "2 0 0", "inf 0 0", "abc 0 0",
                                         "0.5 0.5 0.5", "1 0 0 0"]))  # fmt: skip
        body2 = re.sub(r"direction[^\n]*", f"direction {new}", body, count=1)
    elif how == "length":
        new = data.draw(st.sampled_from(["-1", "nan", "inf", "abc", "", "2e6", "1 2"]))
        body2 = re.sub(r"length[^\n]*", f"length {new}", body, count=1)
    elif how == "dof":
        new = data.draw(st.sampled_from(["tx", "rx rx", "", "rw", "rx ry rz l", "RX rx"]))
        if "dof" in body:
            body2 = re.sub(r"dof[^\n]*", f"dof {new}", body, count=1)
        else:
            body2 = body + f"    dof {new}\n"
    elif how == "name":
        body2 = re.sub(r"name[^\n]*", "name", body, count=1)
    else:
        key = data.draw(st.sampled_from(["name", "direction", "length", "axis"]))
        line = re.search(rf"^[ \t]*{key}[^\n]*\n", body, re.M)
        body2 = body + line.group()
    return text[: b.start(1)] + body2 + text[b.end(1) :]


def asf_zero_limb(text, data):
    bone = data.draw(st.sampled_from(["lhumerus", "lradius", "rhumerus", "rradius", "lfemur",
                                      "ltibia", "rfemur", "rtibia"]), label="limb bone")  # fmt: skip
    m = re.search(rf"name[ \t]+{bone}\b.*?length[ \t]+(\S+)", text, re.S)
    new = data.draw(st.sampled_from(["0", "0.0", "-0", "1e-9"]), label="length")
    return text[: m.start(1)] + new + text[m.end(1) :]


def asf_block_structure(text, data):
    blocks = _bone_blocks(text)
    b = _pick(data, blocks, "bone")
    how = data.draw(st.sampled_from(["no begin", "no end", "twice", "section"]), label="how")
    if how == "no begin":
        return text[: b.start()] + text[b.start(1) :]
    if how == "no end":
        return text[: b.end(1)] + text[b.end() :]
    if how == "twice":
        return text[: b.end()] + "\n" + b.group() + text[b.end() :]
    sec = data.draw(st.sampled_from([":units", ":root", ":bonedata", ":hierarchy"]))
    if data.draw(st.booleans(), label="drop or repeat"):
        return text.replace(sec, "#", 1)
    return text.replace(sec, f"{sec}\n{sec}", 1)


ASF_INVALID = {
    f.__name__: f
    for f in (
        asf_units,
        asf_root_order,
        asf_root_axis,
        asf_bone_axis,
        asf_cycle,
        asf_orphan,
        asf_bad_bone_field,
        asf_zero_limb,
        asf_block_structure,
    )  # fmt: skip
}


def _bone_lines(text):
    return [m for m in re.finditer(r"^([a-z]\w*)((?:[ \t]+\S+)*)[ \t\r]*$", text, re.M)]


def amc_bad_value(text, data):
    lines = [m for m in _bone_lines(text) if m.group(2).strip()]
    m = _pick(data, lines, "bone line")
    values = _tokens(text, m.start(2), m.end(2))
    v = _pick(data, values, "value")
    return _replace(text, v, data.draw(st.sampled_from(BAD_NUMBERS + ("1 2",)), label="bad"))


def amc_lines(text, data):
    lines = _bone_lines(text)
    m = _pick(data, lines, "bone line")
    how = data.draw(st.sampled_from(["delete", "duplicate", "rename", "extra", "drop value"]))
    if how == "delete":
        return text[: m.start()] + text[m.end() + 1 :]
    if how == "duplicate":
        return text[: m.end()] + "\n" + m.group() + text[m.end() :]
    if how == "rename":
        other = data.draw(st.sampled_from(["nosuchbone", "root", "lfemur", "rtibia", "head"])
                          .filter(lambda s: s != m.group(1)))  # fmt: skip
        return text[: m.start(1)] + other + text[m.end(1) :]
    if how == "extra" or not m.group(2).strip():
        return text[: m.end(2)] + " 1.0" + text[m.end(2) :]
    last = _tokens(text, m.start(2), m.end(2))[-1]
    return text[: last.start()] + text[last.end() :]


def amc_frames(text, data):
    how = data.draw(st.sampled_from(["too few", "radians", "frame number"]), label="how")
    if how == "too few":  # 120 Hz: 2 frames are 1 at 60 Hz
        return _trim_amc(text, data.draw(st.integers(1, 2), label="frames"))
    if how == "radians":
        return text.replace(":DEGREES", ":RADIANS", 1)
    numbers = [m for m in re.finditer(r"^\d+[ \t\r]*\n", text, re.M)]
    m = _pick(data, numbers, "frame number")
    return text[: m.start()] + text[m.end() :]


AMC_INVALID = {f.__name__: f for f in (amc_bad_value, amc_lines, amc_frames)}


# ----------------------------------------------------------------------------- DeepMimic, invalid

_WEIRD = ("abc", None, True, False, [1.0], {}, 10**400, -(10**30), "NaN", [])


def dm_bad_value(text, data):
    doc = json.loads(text)
    t = data.draw(st.integers(0, len(doc["Frames"]) - 1), label="frame")
    k = data.draw(st.integers(0, 43), label="value")
    how = data.draw(st.sampled_from(["weird", "nan", "inf", "huge"]), label="how")
    doc["Frames"][t][k] = {"nan": float("nan"), "inf": float("-inf"), "huge": 3e6}.get(
        how, data.draw(st.sampled_from(_WEIRD), label="weird"))  # fmt: skip
    return _dm_text(doc)


def dm_structure(text, data):
    doc = json.loads(text)
    how = data.draw(st.sampled_from(["width", "frames", "dt", "quaternion"]), label="how")
    t = data.draw(st.integers(0, len(doc["Frames"]) - 1), label="frame")
    if how == "width":
        if data.draw(st.booleans()):
            doc["Frames"][t].pop(data.draw(st.integers(0, 43)))
        else:
            doc["Frames"][t].append(0.0)
    elif how == "frames":
        bad = data.draw(st.sampled_from(["abc", 5, [], {}, [1, 2], None, [[]], "missing"]))
        if bad == "missing":
            del doc["Frames"]
            doc["frames"] = []
        else:
            doc["Frames"] = bad
    elif how == "dt":
        doc["Frames"][0][0] = data.draw(st.sampled_from([0.0, -0.033, 1e-9, 5.0, 0]))
    else:
        q = data.draw(st.sampled_from([4, 8, 12, 16, 21, 25, 30, 35, 39]), label="quaternion")
        doc["Frames"][t][q : q + 4] = [0.0, 0.0, 0.0, 0.0]
    return json.dumps(doc) if how == "frames" else _dm_text(doc)


def dm_text(text, data):
    how = data.draw(st.sampled_from(["truncate", "garbage", "nest"]), label="how")
    if how == "truncate":
        return text[: data.draw(st.integers(0, len(text.rstrip()) - 1), label="cut at")]
    if how == "garbage":
        at = data.draw(st.integers(text.index('"Frames"') + 9, len(text.rstrip()) - 1))
        return (
            text[:at] + data.draw(st.sampled_from(["@", "\x00", "\xff", "#", "'", "x"])) + text[at:]
        )
    k = data.draw(st.integers(2000, 200000), label="depth")
    return '{"Frames": ' + "[" * k + "]" * k + "}"


def urdf_bad(text, data):
    joints = ["chest", "neck", "right_hip", "right_knee", "right_ankle", "right_shoulder",
              "right_elbow", "right_wrist", "left_hip", "left_knee", "left_elbow"]  # fmt: skip
    name = data.draw(st.sampled_from(joints), label="joint")
    start = text.index(f'<joint name="{name}"')
    how = data.draw(st.sampled_from(["origin", "rpy", "axis", "missing", "huge"]), label="how")
    if how == "rpy":
        m = re.compile(r'rpy = "([^"]*)"').search(text, start)
        bad = data.draw(st.sampled_from(["0 0 1.57", "a b c", "0 0", "nan 0 0"]), label="rpy")
        return text[: m.start(1)] + bad + text[m.end(1) :]
    if how == "origin":
        m = re.compile(r'xyz = "([^"]*)"').search(text, start)
        bad = data.draw(st.sampled_from(["a b c", "1 2", "nan 0 0", "1e9 0 0", "", "1 2 3 4"]))
        return text[: m.start(1)] + bad + text[m.end(1) :]
    if how == "axis":
        name = data.draw(st.sampled_from(["right_knee", "right_elbow", "left_knee", "left_elbow"]))
        m = re.compile(r'<axis xyz = "([^"]*)" />').search(
            text, text.index(f'<joint name="{name}"')
        )
        if data.draw(st.booleans(), label="remove"):
            return text[: m.start()] + text[m.end() :]
        return (
            text[: m.start(1)]
            + data.draw(st.sampled_from(["0 0 0", "x y z", "0 1"]))
            + text[m.end(1) :]
        )
    if how == "missing":
        return text.replace(f'<joint name="{name}"', f'<joint name="{name}_gone"', 1)
    return text + "<!--" + "x" * (1 << 20) + "-->"


DM_INVALID = {f.__name__: f for f in (dm_bad_value, dm_structure, dm_text)}


# ----------------------------------------------------------------------------- random edits


def random_edit(text: str, data) -> str:
    """One random edit that may or may not leave a valid file."""
    how = data.draw(st.sampled_from(["number", "del line", "dup line", "swap lines", "del token",
                                     "dup token", "swap tokens", "truncate", "insert bytes"]),
                    label="edit")  # fmt: skip
    if how == "number":
        nums = [
            m for m in _tokens(text) if re.fullmatch(r"[-+]?\d*\.?\d+(e[-+]?\d+)?,?", m.group())
        ]
        m = _pick(data, nums, "number")
        value = data.draw(st.one_of(
            st.floats(allow_nan=True, allow_infinity=True).map(repr),
            st.floats(-1e4, 1e4).map(lambda v: f"{v:.6g}"),
            st.integers(-(10**12), 10**12).map(str),
            st.sampled_from(BAD_NUMBERS)), label="value")  # fmt: skip
        return _replace(text, m, value + ("," if m.group().endswith(",") else ""))
    if how in ("del line", "dup line", "swap lines"):
        lines = _lines(text)
        i = data.draw(st.integers(0, len(lines) - 1), label="line")
        if how == "del line":
            del lines[i]
        elif how == "dup line":
            lines.insert(i, lines[i])
        else:
            j = data.draw(st.integers(0, len(lines) - 1), label="other line")
            lines[i], lines[j] = lines[j], lines[i]
        return "\n".join(lines)
    if how in ("del token", "dup token", "swap tokens"):
        toks = _tokens(text)
        m = _pick(data, toks, "token")
        if how == "del token":
            return text[: m.start()] + text[m.end() :]
        if how == "dup token":
            return text[: m.end()] + " " + m.group() + text[m.end() :]
        o = _pick(data, toks, "other token")
        a, b = sorted([m, o], key=lambda x: x.start())
        if a.start() == b.start():
            return text[: a.start()] + text[a.end() :]
        return (
            text[: a.start()] + b.group() + text[a.end() : b.start()] + a.group() + text[b.end() :]
        )
    if how == "truncate":
        return text[: data.draw(st.integers(0, len(text) - 1), label="cut at")]
    at = data.draw(st.integers(0, len(text)), label="at")
    junk = data.draw(st.binary(min_size=1, max_size=12), label="bytes").decode("latin-1")
    return text[:at] + junk + text[at:]


# ----------------------------------------------------------------------------- the tests


def _run_refused(tmp_path, name, files, argv):
    folder = scratch(tmp_path, files)
    line = refused(argv, folder)
    names_a_file(line, files)


def _bvh_invalid(tmp_path, data):
    name = data.draw(st.sampled_from(["daz", "mb"]), label="base")
    text = base(name)[MOTION[name]]
    how = data.draw(st.sampled_from(sorted(BVH_INVALID) + ["bvh_too_few_frames"]), label="how")
    if how == "bvh_too_few_frames":
        text = bvh_too_few_frames(text, data, BVH_SKIP[name])
    else:
        text = BVH_INVALID[how](text, data)
    _run_refused(tmp_path, name, {MOTION[name]: text}, export_argv(name))


def _asf_amc_invalid(tmp_path, data):
    name = data.draw(st.sampled_from(["cmu_amc", "hdm_amc"]), label="base")
    files = dict(base(name))
    if data.draw(st.booleans(), label="mutate the ASF or the AMC"):
        how = data.draw(st.sampled_from(sorted(ASF_INVALID)), label="how")
        files[SKELETON[name]] = ASF_INVALID[how](files[SKELETON[name]], data)
    else:
        how = data.draw(st.sampled_from(sorted(AMC_INVALID)), label="how")
        files[MOTION[name]] = AMC_INVALID[how](files[MOTION[name]], data)
    _run_refused(tmp_path, name, files, export_argv(name))


def _dm_invalid(tmp_path, data):
    files = dict(base("dm"))
    if data.draw(st.integers(0, 3), label="mutate the URDF") == 0:
        files["humanoid.urdf"] = urdf_bad(files["humanoid.urdf"], data)
    else:
        how = data.draw(st.sampled_from(sorted(DM_INVALID)), label="how")
        files["clip.txt"] = DM_INVALID[how](files["clip.txt"], data)
    _run_refused(tmp_path, "dm", files, export_argv("dm"))


def _random(tmp_path, data, names):
    name = data.draw(st.sampled_from(names), label="base")
    files = dict(base(name))
    target = data.draw(st.sampled_from(sorted(files)), label="file")
    files[target] = random_edit(files[target], data)
    folder = scratch(tmp_path, files)
    if refused_or_done(export_argv(name), folder) == 0:
        sane_export(folder)


def _render_invalid(tmp_path, data):
    name = data.draw(st.sampled_from(sorted(BASES)), label="base")
    files = dict(base(name))
    if name in BVH_SKIP:
        how = data.draw(st.sampled_from(["bvh_keyword_before_root", "bvh_bad_frame_value",
                                         "bvh_bad_header", "bvh_bad_channels"]))  # fmt: skip
        files[MOTION[name]] = BVH_INVALID[how](files[MOTION[name]], data)
    elif name == "dm":
        files["clip.txt"] = dm_bad_value(files["clip.txt"], data)
    else:
        how = data.draw(st.sampled_from(["asf_units", "asf_root_axis", "asf_cycle"]))
        files["skel.asf"] = ASF_INVALID[how](files["skel.asf"], data)
    _run_refused(tmp_path, name, files, render_argv(name))


@pytest.fixture
def no_urdf_override(monkeypatch):
    """The DeepMimic clips find ``humanoid.urdf`` next to them, not through the environment."""
    monkeypatch.delenv("GCMFA_DEEPMIMIC_URDF", raising=False)


@pytest.mark.parametrize("profile", PROFILES)
def test_bvh_invalid_by_construction(tmp_path, profile):
    @profile
    @given(data=st.data())
    def check(data):
        _bvh_invalid(tmp_path, data)

    check()


@pytest.mark.parametrize("profile", PROFILES)
def test_asf_amc_invalid_by_construction(tmp_path, profile):
    @profile
    @given(data=st.data())
    def check(data):
        _asf_amc_invalid(tmp_path, data)

    check()


@pytest.mark.parametrize("profile", PROFILES)
def test_deepmimic_invalid_by_construction(tmp_path, no_urdf_override, profile):
    @profile
    @given(data=st.data())
    def check(data):
        _dm_invalid(tmp_path, data)

    check()


@pytest.mark.parametrize("profile", PROFILES)
def test_random_bvh_edits(tmp_path, profile):
    @profile
    @given(data=st.data())
    def check(data):
        _random(tmp_path, data, ["daz", "mb"])

    check()


@pytest.mark.parametrize("profile", PROFILES)
def test_random_asf_amc_and_deepmimic_edits(tmp_path, no_urdf_override, profile):
    @profile
    @given(data=st.data())
    def check(data):
        _random(tmp_path, data, ["cmu_amc", "hdm_amc", "dm"])

    check()


@pytest.mark.parametrize("profile", PROFILES)
def test_render_refuses_invalid_mocap(tmp_path, no_urdf_override, profile):
    @profile
    @given(data=st.data())
    def check(data):
        _render_invalid(tmp_path, data)

    check()


def _random_render(tmp_path, data):
    name = data.draw(st.sampled_from(sorted(BASES)), label="base")
    files = dict(base(name))
    target = data.draw(st.sampled_from(sorted(files)), label="file")
    files[target] = random_edit(files[target], data)
    folder = scratch(tmp_path, files)
    if refused_or_done(render_argv(name), folder) == 0:
        with np.load(folder / "seq" / "groundtruth.npz", allow_pickle=False) as gt:
            for key in gt.files:
                if gt[key].dtype.kind == "f":
                    assert np.all(np.isfinite(gt[key])), f"non-finite {key} in a rendered sequence"


# rendering is slow (the first call compiles): a few examples only
@pytest.mark.parametrize("profile", profiles(fast=4, slow=30))
def test_random_edits_through_render(tmp_path, no_urdf_override, profile):
    @profile
    @given(data=st.data())
    def check(data):
        _random_render(tmp_path, data)

    check()


@pytest.mark.parametrize("name", sorted(BASES))
def test_the_base_files_export(tmp_path, no_urdf_override, name):
    """The unmutated copies are valid: what the fuzz tests mutate is a working input."""
    folder = scratch(tmp_path, base(name))
    assert refused_or_done(export_argv(name), folder) == 0
    sane_export(folder)
