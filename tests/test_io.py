"""detic_memory.io: atomic saves."""
import os
import stat

import pytest

from detic_memory.io import atomic_write


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_atomic_write_keeps_the_users_umask(tmp_path, umask, mode):
    previous = os.umask(umask)
    try:
        path = tmp_path / "summary.json"
        atomic_write(str(path), lambda f: f.write(b"{}"))
        # what open() would have made: 0666 less the umask (a bare mkstemp file is 0600 whatever the umask)
        assert stat.S_IMODE(os.stat(path).st_mode) == mode
        with open(tmp_path / "plain", "wb"):
            pass
        assert stat.S_IMODE(os.stat(tmp_path / "plain").st_mode) == mode
    finally:
        os.umask(previous)


def test_atomic_write_failure_keeps_the_previous_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "results.json"
    path.write_bytes(b"old")

    def broken(f):
        f.write(b"half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        atomic_write(str(path), broken)
    assert path.read_bytes() == b"old" and os.listdir(tmp_path) == ["results.json"]
