"""The cache folder's rules (link/cache.py): folders created 0700 at every level,
folders and entries the user's alone, entries read through one descriptor."""

from __future__ import annotations

import os
import stat

import pytest

from flypend.link.cache import UntrustedCacheError, private_folder, read_trusted, write_atomic


def _mode(path):
    return stat.S_IMODE(os.stat(path).st_mode)


def test_every_missing_level_is_created_private_whatever_the_umask(tmp_path):
    old = os.umask(0)  # a umask that would leave everything open
    try:
        path = private_folder(tmp_path / "a" / "b" / "c", top=tmp_path / "a")
    finally:
        os.umask(old)
    assert [_mode(p) for p in (tmp_path / "a", tmp_path / "a" / "b", path)] == [0o700] * 3


def test_a_writable_folder_of_the_users_loses_go_w_and_an_open_one_stays_readable(tmp_path):
    (tmp_path / "c").mkdir()
    os.chmod(tmp_path / "c", 0o777)
    private_folder(tmp_path / "c")
    assert _mode(tmp_path / "c") == 0o755
    os.chmod(tmp_path / "c", 0o755)
    private_folder(tmp_path / "c")
    assert _mode(tmp_path / "c") == 0o755  # not writable by others: left as the user set it


def test_a_file_where_a_folder_should_be_is_an_error(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(NotADirectoryError):
        private_folder(tmp_path / "f")
    with pytest.raises(OSError):
        private_folder(tmp_path / "f" / "sub", top=tmp_path)
    with pytest.raises(ValueError, match="one of its parents"):
        private_folder(tmp_path / "x", top=tmp_path / "y")


@pytest.mark.skipif(os.geteuid() != 0, reason="giving a folder to another user needs root")
def test_a_folder_of_another_user_is_refused(tmp_path):
    (tmp_path / "c").mkdir(mode=0o700)
    os.chown(tmp_path / "c", 12345, 12345)
    with pytest.raises(UntrustedCacheError, match="belongs to uid 12345"):
        private_folder(tmp_path / "c" / "mavlink", top=tmp_path / "c")


def test_entries_are_read_only_if_regular_own_and_not_writable_by_others(tmp_path):
    f = tmp_path / "e"
    assert read_trusted(f) is None  # missing
    write_atomic(f, b"data")
    assert _mode(f) == 0o600 and read_trusted(f) == b"data"
    os.chmod(f, 0o620)
    with pytest.raises(UntrustedCacheError, match="writable by others"):
        read_trusted(f)
    os.chmod(f, 0o600)
    (tmp_path / "link").symlink_to(f)
    with pytest.raises(UntrustedCacheError, match="symbolic link"):
        read_trusted(tmp_path / "link")
    os.mkfifo(tmp_path / "fifo")
    fd = os.open(tmp_path / "fifo", os.O_RDWR | os.O_NONBLOCK)  # so that open does not wait
    try:
        with pytest.raises(UntrustedCacheError, match="not a regular file"):
            read_trusted(tmp_path / "fifo")
    finally:
        os.close(fd)


def test_a_failed_write_leaves_nothing_behind(tmp_path):
    (tmp_path / "d").mkdir()
    with pytest.raises(OSError):
        write_atomic(tmp_path / "d", b"x")  # a folder is in the way of the rename
    assert [p.name for p in (tmp_path / "d").iterdir()] == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d"]
