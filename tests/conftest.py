"""Shared fixtures: the real FMUs, built once per test session into a private cache."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent
FAULTY = TESTS / "models" / "faulty"

# One FMU cache for the whole session, shared with the child processes the tests start,
# so that every FMU is compiled once and nothing lands in the user's cache.
if "PILEAD_FMI_TEST_CACHE" not in os.environ:
    os.environ["PILEAD_FMI_TEST_CACHE"] = tempfile.mkdtemp(prefix="pilead-fmi-test-cache-")
os.environ["PILEAD_FMI_CACHE"] = os.environ["PILEAD_FMI_TEST_CACHE"]


@pytest.fixture(scope="session")
def fmus() -> dict[tuple[str, int], Path]:
    """Every built-in and test FMU, FMI 2 and 3: {(model, version): path}."""
    from pilead_fmi.build import build_fmu

    out = {}
    for model in ("vcm_actuator", "linear_servo", str(FAULTY)):
        for v in (2, 3):
            b = build_fmu(model, v)
            out[(Path(model).name, v)] = b.path
    return out


@pytest.fixture(scope="session")
def actuator(fmus):
    return fmus[("vcm_actuator", 2)]


@pytest.fixture(scope="session")
def faulty(fmus):
    return fmus[("faulty", 2)]
