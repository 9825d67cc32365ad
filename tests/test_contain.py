"""The FMU is contained in every command: a crash or a hang of the faulty test model ends
the work with one line and exit 3, keeps every finished experiment, and never takes the
tool with it; what the FMU prints goes to the session log, not to our stdout."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pilead_fmi.analysis import AnalysisSettings, analyze
from pilead_fmi.control import Controller
from pilead_fmi.errors import PlantFailed
from pilead_fmi.loop import Experiment
from pilead_fmi.record import SessionRecorder, read_session
from pilead_fmi.runners import ChildRunner, open_plant
from pilead_fmi.session import Session
from pilead_fmi.wiring import PlantSpec


def wiring(faulty: Path, **params: float) -> list[str]:
    args = ["--fmu", str(faulty), "--input", "u", "--output", "y", "--kp0", "300", "--quiet"]
    for k, v in params.items():
        args += ["--param", f"{k}={v}"]
    return args


def pilead(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pilead_fmi.cli", *args], capture_output=True,
                          text=True, timeout=timeout)


def one_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.slow
def test_a_crash_costs_the_experiment_and_keeps_the_ones_before(faulty, tmp_path):
    runner = ChildRunner(PlantSpec(fmu=str(faulty), input="u", output="y",
                                   params={"crash_time": 0.5}))
    setup = runner.setup
    recorder = SessionRecorder(tmp_path / "session.mcap", level="full", metadata={})
    session = Session(runner, setup, recorders=[recorder])
    try:
        ok = session.run(Experiment(Controller.p(100.0), 0.005, 0.3))
        with pytest.raises(PlantFailed) as exc:
            session.run(Experiment(Controller.p(100.0), 0.005, 1.0))
    finally:
        recorder.close()
        runner.close()
    msg = str(exc.value)
    assert "faulty-fmi2.fmu crashed in doStep in experiment 1" in msg and "SIGSEGV" in msg
    log = read_session(tmp_path / "session.mcap")
    assert [e.index for e in log.experiments] == [0]
    assert np.array_equal(log.experiments[0].trace.y_measured, ok.trace.y_measured)
    # The crash report (faulthandler's stack of the child) is in the log, not the error.
    assert any("Fatal Python error" in m for _, m in log.notes)


@pytest.mark.slow
def test_a_crash_ends_tune_with_one_line_and_the_result_kept(faulty, tmp_path):
    done = pilead("tune", *wiring(faulty, crash_time=0.5), "--log-dir", str(tmp_path),
                  "--no-plots")
    assert done.returncode == 3
    line = one_line(done.stderr)
    assert "faulty-fmi2.fmu crashed in doStep in experiment 0" in line
    kept = json.loads(next(tmp_path.glob("*/result.json")).read_text())
    assert kept["completed"] is False and "crashed" in kept["error"]
    assert read_session(next(tmp_path.glob("*/session.mcap"))).truncated is False


@pytest.mark.slow
def test_a_hang_is_killed_after_the_fmu_timeout(faulty, tmp_path):
    done = pilead("zn", *wiring(faulty, hang_time=0.2), "--fmu-timeout", "1",
                  "--log-dir", str(tmp_path), "--no-plots")
    assert done.returncode == 3
    line = one_line(done.stderr)
    assert "hung in doStep in experiment 0: no progress for 1 s" in line
    assert json.loads(next(tmp_path.glob("*/result.json")).read_text())["completed"] is False


@pytest.mark.slow
def test_ctrl_c_ends_a_hung_session_and_keeps_it(faulty, tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "pilead_fmi.cli", "tune",
                             *wiring(faulty, hang_time=0.2), "--log-dir", str(tmp_path),
                             "--no-plots"], stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not list(tmp_path.glob("*/session.mcap")) and time.monotonic() < deadline:
        time.sleep(0.2)
    time.sleep(3.0)  # the child is inside the hung doStep by now
    proc.send_signal(signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    kept = json.loads(next(tmp_path.glob("*/result.json")).read_text())
    assert kept["completed"] is False
    read_session(next(tmp_path.glob("*/session.mcap")))  # finished properly


@pytest.mark.slow
def test_replay_against_a_crashing_fmu(faulty, tmp_path):
    runner, setup = open_plant(PlantSpec(fmu=str(faulty), input="u", output="y"))
    recorder = SessionRecorder(tmp_path / "session.mcap", level="full",
                               metadata={"plant": {"fmu": str(faulty), "input": "u",
                                                   "output": "y"}})
    with runner.plant:
        Session(runner, setup, recorders=[recorder]).run(
            Experiment(Controller.p(100.0), 0.005, 0.3))
    recorder.close()
    done = pilead("replay", str(tmp_path / "session.mcap"), "--against", str(faulty),
                  "--param", "crash_time=0.1")
    assert done.returncode == 3
    assert "faulty-fmi2.fmu crashed in doStep, open loop" in one_line(done.stderr)
    done = pilead("replay", str(tmp_path / "session.mcap"), "--against", str(faulty),
                  "--json", "-")
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["rms_error"] == 0.0


@pytest.mark.slow
def test_what_the_fmu_prints_goes_to_the_log_not_stdout(faulty, tmp_path):
    # The FMU fails its first experiment at 0.5 s: a short session, with an FMU error too.
    done = pilead("zn", *wiring(faulty, chatter=1, fail_time=0.5), "--log-dir", str(tmp_path),
                  "--no-plots", "--json", "-", "--log", "summary")
    data = json.loads(done.stdout)  # valid JSON: nothing of the FMU's in it
    assert "faulty solver" not in done.stdout and "faulty solver" not in done.stderr
    assert done.returncode == 3 and data["experiments"] == 1
    assert "simulated failure at t = 0.5" in one_line(done.stderr)
    notes = [m for _, m in read_session(next(tmp_path.glob("*/session.mcap"))).notes]
    printed = [m for m in notes if m.startswith("FMU output: ")]
    # at least once per experiment (every reset initialises), stdout and stderr alike, escaped
    assert sum("initialised" in m for m in printed) >= data["experiments"]
    assert any("a word on stderr" in m for m in printed)
    assert all("\033" not in m for m in printed)
    assert any("\\x1b[1;32m" in m for m in printed)


@pytest.mark.slow
def test_in_process_is_still_there(faulty, tmp_path):
    done = pilead("zn", *wiring(faulty, fail_time=0.5), "--in-process", "--log", "off",
                  "--no-plots", "--log-dir", str(tmp_path))
    assert done.returncode == 3
    assert "simulated failure at t = 0.5" in one_line(done.stderr)
    assert os.listdir(tmp_path)


@pytest.mark.slow
def test_a_figure_process_that_crashes_costs_the_pngs_not_the_session(tmp_path, monkeypatch):
    """The figures are drawn in a process of their own: where it dies (here matplotlib
    segfaults as it starts), the session still finishes, with a warning, its result
    and log complete and no PNG claimed that was not drawn."""
    if not Path("/proc/self/cmdline").exists():
        pytest.skip("needs /proc to pick the figure process out")
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(
        "import os, signal\n"
        "if b'serve_figures' in open('/proc/self/cmdline', 'rb').read():\n"
        "    os.kill(os.getpid(), signal.SIGSEGV)\n")
    monkeypatch.setenv("PYTHONPATH", str(site))
    done = pilead("zn", "--model", "linear_servo", "--kp0", "300", "--robustness", "off",
                  "--quiet", "--log-dir", str(tmp_path / "logs"))
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr
    assert "the figures were not all drawn" in done.stderr and "SIGSEGV" in done.stderr
    folder = next((tmp_path / "logs").iterdir())
    assert (folder / "result.json").exists() and (folder / "session.mcap").exists()
    assert not list(folder.glob("*.png"))
    assert json.loads((folder / "result.json").read_text())["completed"] is True


@pytest.mark.slow
def test_the_childs_trace_is_the_in_process_trace_bit_for_bit():
    """The hand-over leaves out the channels that follow from the experiment (t, r, d, e)
    and makes them again here: the trace is still the one the loop recorded, press of the
    disturbance included."""
    from pilead_fmi.loop import Pulse

    child = ChildRunner(PlantSpec())
    try:
        s = child.setup
        exp = Experiment(Controller.pi(300.0, 0.3), x_ref=s.x0 + 0.01, x0=s.x0, duration=0.6,
                         u_ff=s.u_ff,
                         disturbance=Pulse(start=0.3, ramp=0.01, hold=0.1, amplitude=2.0))
        got = child.run(exp, 3, 7)
        # and the reading made in the child is the one made here of the trace it sent
        read, response = child.run_and_read(exp, 3, 7, AnalysisSettings(), s.u_range)
    finally:
        child.close()
    runner, _ = open_plant(PlantSpec())
    with runner.plant:
        want = runner.run(exp, 3, 7)
    assert want.aborted is None and want.n == exp.ticks(want.dt)
    assert list(got.channels) == list(want.channels)
    for name in want.channels:
        np.testing.assert_array_equal(got.channels[name], want.channels[name], err_msg=name)
        np.testing.assert_array_equal(read.channels[name], want.channels[name], err_msg=name)
    assert np.any(want.d != 0)
    here = analyze(want, AnalysisSettings(), s.u_range)
    assert repr(response) == repr(here) and response.disturbance is not None


def test_a_child_dead_before_its_first_request_is_reported_not_started_on_a_closed_fd():
    """A child whose stderr was a descriptor handed over at its start (the plant's output
    pump) cannot be started again once that copy is closed: its death is reported as it
    is. One whose stderr can be opened again (the figures' /dev/null) is started again."""
    from pilead_fmi.supervise import Child, ChildDied

    read_end, write_end = os.pipe()
    child = Child("import os; os._exit(7)", stderr=write_end)
    child.start()
    os.close(write_end)  # as the plant process does: the child holds it
    first = child.proc
    first.wait()
    try:
        with pytest.raises(ChildDied, match="exited with status 7"):
            child.call("run", None, 5.0)
    finally:
        os.close(read_end)
    assert child.proc is first  # not started again on a number that is no longer its own
    again = Child("import os; os._exit(7)", stderr=subprocess.DEVNULL)
    again.start()
    first = again.proc
    first.wait()
    with pytest.raises(ChildDied, match="exited with status 7"):
        again.call("run", None, 5.0)
    assert again.proc is not first  # started again, and died again


@pytest.mark.slow
def test_the_next_session_of_a_process_draws_in_the_same_figure_process(tmp_path,
                                                                       monkeypatch):
    """A batch slot runs scenario after scenario: the second session's PNGs are drawn by the
    figure process the first one used (matplotlib imported once), and a figure process that
    died meanwhile is replaced, its session's PNGs still drawn. A notebook that changed its
    folder between two sessions gets the PNGs in its relative log_dir, where it looks."""
    from pilead_fmi import figures
    from pilead_fmi.api import run_session
    from pilead_fmi.tuning import TuningSettings

    def session(name: str, log_dir: Path = tmp_path) -> list[str]:
        out = run_session(PlantSpec(model="linear_servo"),
                          TuningSettings(kp0=300.0, robustness="off"), command="zn",
                          log="off", log_dir=log_dir, session_id=name, progress=False,
                          isolate=False)
        assert all(p.is_file() for p in out.files)
        return sorted(p.name for p in out.files if p.suffix == ".png")

    figures._close_spares()
    first = session("one")
    assert first and len(figures._SPARE) == 1
    pid = figures._SPARE[0].proc.pid
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")
    assert session("two", Path("logs")) == first
    assert sorted(p.name for p in (tmp_path / "elsewhere/logs/two").glob("*.png")) == first
    assert [c.proc.pid for c in figures._SPARE] == [pid]
    figures._SPARE[0].kill()
    assert session("three") == first
    assert len(figures._SPARE) == 1 and figures._SPARE[0].proc.pid != pid
    figures._close_spares()


@pytest.mark.slow
def test_a_finish_cut_short_by_ctrl_c_does_not_keep_its_figure_process(tmp_path):
    """Ctrl-C while the session waits for its last PNGs: the figure process is in the middle
    of a request, and its answer would reach the next session's first request, so it is
    killed, not kept for the next session (a notebook's next tune)."""
    import threading

    from pilead_fmi import figures
    from pilead_fmi.api import run_session
    from pilead_fmi.tuning import TuningSettings

    out = run_session(PlantSpec(model="linear_servo"),
                      TuningSettings(kp0=300.0, robustness="off"), command="zn", log="off",
                      log_dir=tmp_path, session_id="one", progress=False, isolate=False)
    figures._close_spares()
    renderer = figures.Renderer(out.result, tmp_path / "two")
    child = renderer._child
    child.proc.send_signal(signal.SIGSTOP)  # it cannot answer before the Ctrl-C
    timer = threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGINT))
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            renderer.finish()
    finally:
        timer.cancel()
        if child.alive():
            child.proc.send_signal(signal.SIGCONT)
            child.kill()
    assert child not in figures._SPARE and child.proc.poll() is not None


@pytest.mark.parametrize("isolate", [False, True])
def test_an_fmu_that_exits_the_process_is_no_success(faulty, tmp_path, isolate):
    """exit(0) in doStep: in-process, the guard says so and exits 3; supervised, the
    plant's process died (exit 3 too)."""
    done = pilead("zn", *wiring(faulty, exit_time=0.2, exit_code=0), "--log-dir",
                  str(tmp_path), "--no-plots", *([] if isolate else ["--in-process"]))
    assert done.returncode == 3, done.stderr
    line = one_line(done.stderr)
    assert ("ended the process" in line) if not isolate else ("experiment 0" in line), line


def _marked(mark: str) -> list[int]:
    """The processes whose environment holds ``mark``."""
    found = []
    for env in Path("/proc").glob("[0-9]*/environ"):
        try:
            if mark.encode() in env.read_bytes():
                found.append(int(env.parent.name))
        except OSError:
            continue
    return found


@pytest.mark.parametrize("how", ["ends", "killed"])
def test_an_fmu_that_forks_leaves_nothing_behind(faulty, tmp_path, how):
    """Three children forked at initialisation (they sleep until killed) go with the plant's
    process group: when the session ends, and when the tool itself is SIGKILLed."""
    import uuid

    mark = f"PILEAD_TEST_MARK={uuid.uuid4().hex}"
    env = {**os.environ, mark.split("=")[0]: mark.split("=")[1]}
    args = [sys.executable, "-m", "pilead_fmi.cli", "zn",
            *wiring(faulty, forks=3, **({"hang_time": 0.2} if how == "killed" else {})),
            "--robustness", "off", "--log-dir", str(tmp_path), "--no-plots"]
    proc = subprocess.Popen(args, env=env, stderr=subprocess.PIPE, text=True)
    if how == "killed":
        deadline = time.monotonic() + 60
        while len(_marked(mark)) < 5 and time.monotonic() < deadline:  # tool, plant, forks
            time.sleep(0.1)
        assert len(_marked(mark)) >= 5
        proc.kill()
    proc.communicate(timeout=120)
    deadline = time.monotonic() + 5
    while _marked(mark) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = _marked(mark)
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    assert not left, f"{len(left)} processes left behind"


def test_the_fmus_last_log_words_stand_beside_its_error(faulty, tmp_path):
    """A drive that says why in its log (here each step's command, category logDebug), then
    fails with a bare error: the one line quotes both."""
    done = pilead("zn", *wiring(faulty, step_log=1, fail_time=0.05), "--robustness", "off",
                  "--log-dir", str(tmp_path), "--no-plots")
    assert done.returncode == 3
    line = one_line(done.stderr)
    assert "simulated failure at t = 0.05 s (its log before: [logDebug] commanded u = " in line
    kept = json.loads(next(tmp_path.glob("*/result.json")).read_text())
    assert "[logDebug] commanded u = " in kept["error"]
