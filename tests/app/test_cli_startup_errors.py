"""Start-up errors of ``rehab serve`` (issue 12, item 7): one line naming the cause and the fix, exit
status non-zero, no traceback. Real ``rehab serve`` subprocesses."""

from __future__ import annotations

import socket
import subprocess
from pathlib import Path
from typing import Iterator

import pytest

from tests.support.server import free_port, serve_subprocess


def _run(data: Path | None, port: int, **kw: object) -> tuple[int, list[str]]:
    proc = serve_subprocess(data, port, **kw)
    rc = proc.wait(60)
    proc.output.join(5)
    return rc, [x for x in proc.output.text().splitlines() if x.strip()]


@pytest.fixture
def read_only_dir(tmp_path: Path) -> Iterator[Path]:
    """A read-only file system (root ignores permission bits, so a chmod would not do)."""
    mnt = tmp_path / "ro"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=100k", "tmpfs", str(mnt)], capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a read-only tmpfs here: {r.stderr.decode().strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_read_only_data_dir(read_only_dir: Path) -> None:
    rc, lines = _run(read_only_dir, free_port())
    assert rc != 0 and len(lines) == 1, lines
    assert lines[0].startswith("rehab serve: the data directory") and "is read-only" in lines[0]
    assert "--data-dir" in lines[0]


def test_missing_data_dir_that_cannot_be_created(read_only_dir: Path, tmp_path: Path) -> None:
    rc, lines = _run(read_only_dir / "clinic" / "data", free_port())
    assert rc != 0 and len(lines) == 1 and "clinic/data" in lines[0] and "--data-dir" in lines[0], lines
    # under a file rather than a directory
    (tmp_path / "afile").write_text("x")
    rc, lines = _run(tmp_path / "afile" / "data", free_port())
    assert rc != 0 and len(lines) == 1 and "cannot be used" in lines[0] and "--data-dir" in lines[0], lines


def test_unreachable_database(tmp_path: Path) -> None:
    pytest.importorskip("psycopg")
    url = f"postgresql+psycopg://rehab:pw@127.0.0.1:{free_port()}/rehab"
    rc, lines = _run(tmp_path / "data", free_port(), database_url=url)
    assert rc != 0 and len(lines) == 1, lines
    assert "the database 127.0.0.1:" in lines[0] and "does not answer" in lines[0] and "DATABASE_URL" in lines[0]
    assert "pw" not in lines[0]  # the password is not printed


def test_port_in_use(tmp_path: Path) -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        rc, lines = _run(tmp_path / "data", port)
    assert rc != 0 and len(lines) == 1, lines
    assert f"the API port {port} on 127.0.0.1 is in use" in lines[0] and "--port" in lines[0]
