"""What ran is kept: a second Ctrl-C however soon after the first, and a disk the log fills,
leave result.json (completed: false) and one line that says where and what is kept."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest


def wiring(fmu: Path, **params: float) -> list[str]:
    out = ["--fmu", str(fmu), "--input", "u", "--output", "y", "--kp0", "300",
           "--robustness", "off"]
    for k, v in params.items():
        out += ["--param", f"{k}={v}"]
    return out


@pytest.mark.parametrize("gap_ms", [0.0, 1.0, 1.5])
def test_a_double_ctrl_c_keeps_the_result(faulty, tmp_path, gap_ms):
    proc = subprocess.Popen([sys.executable, "-m", "pilead_fmi.cli", "zn",
                             *wiring(faulty, hang_time=0.2), "--log-dir", str(tmp_path),
                             "--no-plots", "-q"], stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not list(tmp_path.glob("*/session.mcap")) and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)  # inside the hung doStep
    proc.send_signal(signal.SIGINT)
    time.sleep(gap_ms / 1000)
    proc.send_signal(signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise
    assert proc.returncode == 130 and "Traceback" not in err, err
    kept = json.loads(next(tmp_path.glob("*/result.json")).read_text())
    assert kept["completed"] is False
    assert not list(tmp_path.glob("*/.result.json*")), "a reservation or temporary left"


def test_the_result_goes_into_the_room_held_for_it(tmp_path):
    from pilead_fmi.outputs import reserve, write_json

    target = tmp_path / "result.json"
    spare = reserve(target, 4096)
    assert spare is not None and spare.stat().st_size == 4096
    write_json({"completed": False}, target, reserved=spare)
    assert json.loads(target.read_text()) == {"completed": False} and not spare.exists()
    spare = reserve(target, 8)  # too small: written the usual way, the old one replaced
    write_json({"completed": True, "pad": "x" * 100}, target, reserved=spare)
    assert json.loads(target.read_text())["completed"] is True


def _tmpfs_shell() -> list[str] | None:
    """A shell in a mount namespace of its own, where a small tmpfs can be mounted (root,
    or an unprivileged user namespace); None where neither is allowed."""
    unshare = shutil.which("unshare")
    if unshare is None:
        return None
    for prefix in ([unshare, "-m"], [unshare, "-rm"]):
        probe = subprocess.run([*prefix, "sh", "-c", "mount -t tmpfs -o size=1m tmpfs /mnt"],
                               capture_output=True)
        if probe.returncode == 0:
            return [*prefix, "sh", "-c"]
    return None


def test_a_full_log_disk_keeps_the_result_and_says_where(tmp_path):
    shell = _tmpfs_shell()
    if shell is None:
        pytest.skip("cannot mount a small tmpfs here (needs root or user namespaces)")
    disk = tmp_path / "disk"
    disk.mkdir()
    script = (f"mount -t tmpfs -o size=3m tmpfs {disk} && "
              f"{sys.executable} -m pilead_fmi.cli zn --model linear_servo --kp0 300 "
              f"--robustness off --log-dir {disk}/logs -q > /dev/null 2> {tmp_path}/err; "
              f"echo $? > {tmp_path}/rc; cp {disk}/logs/*/result.json {tmp_path}/ ; "
              f"ls -a {disk}/logs/* > {tmp_path}/ls")
    subprocess.run([*shell, script], timeout=300)
    err = (tmp_path / "err").read_text()
    assert (tmp_path / "rc").read_text().strip() == "3", err
    line = err.strip().splitlines()[-1]
    assert "No space left on device" in line and f"{disk}/logs/" in line, err
    assert "result.json holds the result so far" in line and "Traceback" not in err
    assert json.loads((tmp_path / "result.json").read_text())["completed"] is False
    listing = (tmp_path / "ls").read_text().split()
    assert not [n for n in listing if n.endswith(".tmp") or n.endswith(".reserved")], listing


def test_batch_reports_are_written_whole_or_named_as_lost(tmp_path):
    from test_matrix import BASE

    from pilead_fmi.batch import reports, scenario
    from pilead_fmi.batch.matrix import load
    from pilead_fmi.errors import CannotFinish

    path = tmp_path / "m.toml"
    path.write_text(BASE)
    out = tmp_path / "out"
    matrix = load(path, out=out)
    summaries = [dict(scenario.error_summary(s, "crash", "the FMU said y\u202egnp.exe"),
                      index=i) for i, s in enumerate(matrix.scenarios)]
    report = reports.batch_summary(matrix, summaries, "2026-12-23T00:00:00", 1.0,
                                   "this machine", 1, 60.0)
    spare = reports.reserve_reports(out, len(summaries))
    assert spare is not None and spare.is_file()
    (out / "summary.csv").mkdir()  # a report that cannot be written
    with pytest.raises(CannotFinish) as exc:
        reports.write_reports(report, out, reserved=spare)
    line = str(exc.value)
    assert f"could not all be written to {out}" in line and "lost summary.csv" in line
    assert "written summary.json, summary.md, junit.xml" in line
    assert not spare.exists() and not list(out.glob(".*tmp")), list(out.iterdir())
    md = (out / "summary.md").read_text()
    assert "\u202e" not in md and "y\\u202egnp.exe" in md
    assert json.loads((out / "summary.json").read_text())["counts"]["errors"] == 4
