"""Shared test set-up: a stack started by a test announces its hub in a folder of the test
session's own, not in the user's (``hoid_fsim.bus.session.hub_file``)."""

from __future__ import annotations

import os
import tempfile


def pytest_configure(config):
    os.environ.setdefault("HOID_FSIM_RUNTIME_DIR", tempfile.mkdtemp(prefix="hoid-fsim-run-"))
