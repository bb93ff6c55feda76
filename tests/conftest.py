"""Session-wide test setup."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator

import pytest


@pytest.fixture(scope="session", autouse=True)
def temporary_files_under_pytests_root(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """Every launch makes its run directory with ``tempfile`` (``swarm.launch``: logs,
    traces, write-ahead logs) and keeps it for the user to read, and registers itself
    as the newest swarm in ``$SWARM_HOME/current`` (``swarm.control``: what ``swarm
    status`` and ``swarm net`` talk to).  In a test session both go under pytest's own
    temporary root, which pytest prunes, instead of the system's temporary directory
    and the user's ``~/.swarm`` -- where a user's ``swarm net loss`` would reach a
    test's swarm: ``tempfile.tempdir`` for this process, ``TMPDIR`` and ``SWARM_HOME``
    for it and the ``swarm`` processes the tests start."""
    root = tmp_path_factory.mktemp("tmp")
    settings = {"TMPDIR": str(root), "SWARM_HOME": str(root / "swarm-home")}
    saved_dir, saved_env = tempfile.tempdir, {k: os.environ.get(k) for k in settings}
    tempfile.tempdir = str(root)
    os.environ.update(settings)
    yield
    tempfile.tempdir = saved_dir
    for key, value in saved_env.items():
        if value is None:
            del os.environ[key]
        else:
            os.environ[key] = value
