"""linkvla-bench pins the process to --threads cores; the tests run it in process, so each gives them back."""

from __future__ import annotations

import os

import pytest


@pytest.fixture(autouse=True)
def _cores_restored():
    cores = os.sched_getaffinity(0)
    yield
    os.sched_setaffinity(0, cores)
