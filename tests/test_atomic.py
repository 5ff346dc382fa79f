"""Outputs are all-or-nothing, get the user's umask, and never replace what the user made."""

import os
import stat

import numpy as np
import pytest

from gcmfa.atomic import (
    MARKER,
    atomic_dir,
    atomic_file,
    check_output_dir,
    check_output_file,
    output_owner,
)
from gcmfa.errors import InputError


def _mode(path):
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_outputs_get_the_users_umask(tmp_path, umask):
    old = os.umask(umask)
    try:
        with atomic_file(tmp_path / "a.npy") as tmp:
            np.save(tmp, np.zeros(2))
        with atomic_dir(tmp_path / "seq", command="render") as tmp:
            (tmp / "x.txt").write_text("x")
    finally:
        os.umask(old)
    assert _mode(tmp_path / "a.npy") == 0o666 & ~umask
    assert _mode(tmp_path / "seq") == 0o777 & ~umask


def test_a_failed_write_leaves_nothing(tmp_path):
    with pytest.raises(RuntimeError):
        with atomic_file(tmp_path / "a.npy") as tmp:
            tmp.write_text("half")
            raise RuntimeError
    with pytest.raises(RuntimeError):
        with atomic_dir(tmp_path / "seq", command="render") as tmp:
            (tmp / "x").write_text("half")
            raise RuntimeError
    assert list(tmp_path.iterdir()) == []


def test_a_folder_is_replaced_only_if_the_same_command_wrote_it(tmp_path):
    seq = tmp_path / "seq"
    with atomic_dir(seq, command="render") as tmp:
        (tmp / "one").write_text("1")
    assert output_owner(seq) == "render" and (seq / MARKER).exists()
    with pytest.raises(InputError, match="--force"):
        check_output_dir(seq, command="render")
    with atomic_dir(seq, command="render", force=True) as tmp:
        (tmp / "two").write_text("2")
    assert sorted(p.name for p in seq.iterdir()) == sorted([MARKER, "two"])
    with pytest.raises(InputError, match="did not write"):
        check_output_dir(seq, command="demo", force=True)  # another command's output


def test_a_users_folder_is_never_replaced(tmp_path):
    user = tmp_path / "thesis"
    user.mkdir()
    (user / "chapter1.tex").write_text("precious")
    for force in (False, True):
        with pytest.raises(InputError, match="did not write"):
            with atomic_dir(user, command="render", force=force):
                pass
    assert (user / "chapter1.tex").read_text() == "precious"
    (user / MARKER).write_text("{not json")  # a broken marker is no marker
    with pytest.raises(InputError, match="did not write"):
        check_output_dir(user, command="render", force=True)
    empty = tmp_path / "empty"
    empty.mkdir()
    assert check_output_dir(empty, command="render") == empty  # an empty folder is fine


def test_output_files(tmp_path):
    (tmp_path / "mine.npz").write_text("user data")
    with pytest.raises(InputError, match="--force"):
        check_output_file(tmp_path / "mine.npz")
    assert check_output_file(tmp_path / "mine.npz", force=True)
    with pytest.raises(InputError, match="folder"):
        check_output_file(tmp_path)
    with pytest.raises(InputError, match="not a folder"):
        check_output_file(tmp_path / "mine.npz" / "inside.npz")
    assert check_output_file(tmp_path / "new" / "deep" / "out.npz")  # parents are created later
