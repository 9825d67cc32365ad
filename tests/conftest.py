"""Shared fixtures: the real FMUs, built once per test session into a private cache."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent
FAULTY = TESTS / "models" / "faulty"
TWO_MASS = TESTS / "models" / "two_mass"
DEAD_TIME_LAG = TESTS / "models" / "dead_time_lag"
CLIPPING = TESTS / "models" / "clipping_drive"
RESONANT = TESTS / "models" / "resonant_servo"
VENDOR = TESTS / "vendor"

# A run started in the background of a non-interactive shell ignores SIGINT, and so would
# every command the tests start (an ignored signal is inherited): the Ctrl-C tests need it.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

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


@pytest.fixture(scope="session")
def two_mass() -> Path:
    """tests/models/two_mass (FMI 2): a stiff servo with a motor-side antiresonance and
    resonance, built once per test session."""
    from pilead_fmi.build import build_fmu

    return build_fmu(str(TWO_MASS), 2).path


@pytest.fixture(scope="session")
def dead_time_lag() -> Path:
    """tests/models/dead_time_lag (FMI 2): dead time over lag, in mm, built once."""
    from pilead_fmi.build import build_fmu

    return build_fmu(str(DEAD_TIME_LAG), 2).path


@pytest.fixture(scope="session")
def clipping_drive() -> Path:
    """tests/models/clipping_drive: a linear servo behind a drive that clips (and slews)."""
    from pilead_fmi.build import build_fmu

    return build_fmu(str(CLIPPING), 2).path


@pytest.fixture(scope="session")
def resonant_servo() -> Path:
    """tests/models/resonant_servo: a linear servo with a lightly damped resonance."""
    from pilead_fmi.build import build_fmu

    return build_fmu(str(RESONANT), 2).path


@pytest.fixture(scope="session")
def dc_servo() -> Path:
    """The vendor's DC servo (tests/vendor/dc_servo.py) exported by pythonfmu, once per test
    session, into the session's cache: an FMU from another exporter, as a user brings it."""
    return export_vendor("dc_servo", "DCServo")


@pytest.fixture(scope="session")
def ringing_axis() -> Path:
    """The bare axis of tests/vendor/ringing_axis.py, whose P loop rings fast and briefly,
    exported by pythonfmu once per test session."""
    return export_vendor("ringing_axis", "RingingAxis")


@pytest.fixture(scope="session")
def leadscrew_axis() -> Path:
    """The vendor's slew-limited lead-screw axis (tests/vendor/leadscrew_axis.py), in mm,
    exported by pythonfmu once per test session."""
    return export_vendor("leadscrew_axis", "LeadscrewAxis")


def export_vendor(module: str, name: str) -> Path:
    """tests/vendor/MODULE.py exported by pythonfmu into the session's cache as NAME.fmu
    (skips where pythonfmu is missing or ships no binary for this platform)."""
    try:
        import fmpy
        import pythonfmu
    except ImportError:
        pytest.skip("pythonfmu is not installed: pip install -e '.[test]'")
    shipped = Path(pythonfmu.__file__).parent / "resources" / "binaries"
    if not (shipped / fmpy.platform).is_dir():
        pytest.skip(f"pythonfmu {pythonfmu.__version__} ships no binary for {fmpy.platform} "
                    f"(only {', '.join(sorted(p.name for p in shipped.iterdir()))}): it cannot "
                    "build an FMU that runs here")
    out = Path(os.environ["PILEAD_FMI_TEST_CACHE"]) / "vendor"
    fmu = out / f"{name}.fmu"
    if not fmu.is_file():
        out.mkdir(exist_ok=True)
        # In a process of its own: the exporter imports the model's module to describe it.
        done = subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f",
                               str(VENDOR / f"{module}.py"), "-d", str(out)],
                              capture_output=True, text=True, timeout=300, cwd=out)
        assert done.returncode == 0 and fmu.is_file(), \
            f"pythonfmu could not export tests/vendor/{module}.py:\n{done.stdout}{done.stderr}"
    return fmu


@pytest.fixture(scope="session")
def format1_log(tmp_path_factory) -> Path:
    """A session log of format 1 (every channel in /ticks), made once per test session."""
    from logfiles import write_format1

    return write_format1(tmp_path_factory.mktemp("format1") / "format1.mcap")


SCHEMA = TESTS.parent / "docs" / "result.schema.json"


def _is_result(data: object) -> bool:
    return isinstance(data, dict) and {"schema_version", "plant", "completed"} <= set(data)


@pytest.fixture(scope="session", autouse=True)
def results_fit_the_published_schema(tmp_path_factory):
    """Every result JSON the tests produced (in their temporary folders, by this process or
    a child) is valid against docs/result.schema.json, checked by jsonschema at the end."""
    yield
    try:
        import jsonschema
    except ImportError:  # the test extra has it; a bare install checks nothing here
        return
    import json

    validator = jsonschema.Draft202012Validator(json.loads(SCHEMA.read_text()))
    bad = []
    for path in Path(tmp_path_factory.getbasetemp()).rglob("*.json"):
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        if _is_result(data):
            errors = sorted(validator.iter_errors(data), key=lambda e: list(e.path))
            if errors:
                e = errors[0]
                bad.append(f"{path}: {'.'.join(map(str, e.path))}: {e.message}")
    assert not bad, "result JSONs that break docs/result.schema.json:\n" + "\n".join(bad)
