"""A coarser loop where an FMU cannot take 1e-4 s steps (--dt): named before anything runs,
then run at the tick it takes, recorded on that tick and replayed as it ran."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from pilead_fmi.record import read_session


def pilead(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pilead_fmi.cli", *args], capture_output=True,
                          text=True, timeout=300)


@pytest.mark.slow
def test_an_fmu_that_needs_1_ms_runs_at_dt_1_ms(faulty, tmp_path):
    wiring = ["--fmu", str(faulty), "--input", "u", "--output", "y", "--kp0", "30",
              "--travel=-1,1", "--param", "min_step=0.001", "--robustness", "off",
              "--no-plots", "--log-dir", str(tmp_path)]
    done = pilead("zn", *wiring)
    assert done.returncode == 2
    (line,) = done.stderr.strip().splitlines()
    assert "cannot take a communication step of 0.0001 s" in line and "--dt" in line
    done = pilead("zn", *wiring, "--dt", "0.001", "--json", str(tmp_path / "live.json"))
    assert "Traceback" not in done.stderr and done.returncode in (0, 3), done.stderr
    live = json.loads((tmp_path / "live.json").read_text())
    assert live["experiments"] > 3
    log = read_session(next(tmp_path.glob("*-zn-*/session.mcap")))
    trace = log.experiments[0].trace
    assert trace.dt == 0.001 and np.allclose(np.diff(trace.t), 0.001)
    # the MCAP timeline runs on the same tick: 1 ms between ticks, in whole ns
    assert log.metadata["timeline"]["tick_ns"] == 1_000_000  # the session's own tick
    done = pilead("replay", str(next(tmp_path.glob("*-zn-*/session.mcap"))), "--log", "off",
                  "--no-plots", "--json", str(tmp_path / "replay.json"), "--log-dir",
                  str(tmp_path / "replays"))
    replayed = json.loads((tmp_path / "replay.json").read_text())
    for k in ("zn", "runs", "evaluation"):
        assert replayed.get(k) == live.get(k)


@pytest.mark.slow
def test_dt_is_checked_where_it_enters(tmp_path):
    for bad in ("0", "-1e-4", "0.5", "1.5e-7", "nan"):
        done = pilead("zn", "--model", "linear_servo", "--kp0", "300", f"--dt={bad}",
                      "--log", "off", "--no-plots", "--log-dir", str(tmp_path))
        assert done.returncode == 2 and "--dt: must be a" in done.stderr, done.stderr
