"""Session-wide test setup."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator

import pytest


@pytest.fixture(scope="session", autouse=True)
def temporary_files_under_pytests_root(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """Every launch makes its run directory with ``tempfile`` (``swarm.launch``: logs,
    traces, write-ahead logs) and keeps it for the user to read.  In a test session they
    go under pytest's own temporary root, which pytest prunes, instead of piling up in
    the system's: ``tempfile.tempdir`` for this process, ``TMPDIR`` for the ``swarm``
    processes the tests start."""
    root = str(tmp_path_factory.mktemp("tmp"))
    saved_dir, saved_env = tempfile.tempdir, os.environ.get("TMPDIR")
    tempfile.tempdir, os.environ["TMPDIR"] = root, root
    yield
    tempfile.tempdir = saved_dir
    if saved_env is None:
        del os.environ["TMPDIR"]
    else:
        os.environ["TMPDIR"] = saved_env
