"""pilead-fmi batch: the example matrix on one slot, two slots and a real Dask cluster with
the same results; a segfaulting, a hanging and a failing FMU each cost one scenario; bad
settings and FMU variables stop before anything runs; junit.xml read back with junitparser.
The matrix language itself, which starts no process, is tested in test_matrix.py.

Everything runs for real: the command in a subprocess, its scenarios in child processes,
a dask scheduler and worker as separate processes.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_matrix import BASE, bad

from pilead_fmi import batch
from pilead_fmi.batch import criteria, executors, matrix, reports, scenario, validate
from pilead_fmi.errors import CannotFinish
from pilead_fmi.record import read_session
from pilead_fmi.wiring import PlantSpec

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "matrix.toml"

# Short experiments keep the 8 scenarios of the example to well under a second each; the
# procedure and the criteria stay those of the example.
SHORT_SETTINGS = """[scenario.settings]
x_ref = 0.009
periods = 6
min_duration = 0.4
max_duration = 3.0
step_duration = 0.6
compare_steps = [0.01]
disturbance_start = 0.3
disturbance_hold = 0.3
disturbance_duration = 1.0
refine = 0.05
"""

def env(**extra: str) -> dict[str, str]:
    """The environment of the commands: one BLAS thread, no CI summary unless asked."""
    e = {k: v for k, v in os.environ.items() if k != "GITHUB_STEP_SUMMARY"}
    e.update(OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    e.update(extra)
    return e


def pilead(*args: str, timeout: float = 120, **extra: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pilead_fmi.cli", *args], capture_output=True,
                          text=True, env=env(**extra), timeout=timeout, cwd=ROOT)


def summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


# -- the example matrix, three ways ----------------------------------------------------------


@pytest.fixture(scope="module")
def small_example(tmp_path_factory) -> Path:
    text = EXAMPLE.read_text()
    block = "[scenario.settings]\nx_ref = 0.009\n"
    assert block in text, "the example's settings block changed: update SHORT_SETTINGS"
    path = tmp_path_factory.mktemp("matrix") / "matrix.toml"
    path.write_text(text.replace(block, SHORT_SETTINGS))
    return path


def _dask_cli() -> str:
    near = Path(sys.executable).parent / "dask"
    return str(near) if near.exists() else (shutil.which("dask") or "dask")


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    """A dask scheduler and one single-threaded worker, separate processes on this machine."""
    distributed = pytest.importorskip("distributed")
    folder = tmp_path_factory.mktemp("dask")
    sched_file = folder / "scheduler.json"
    procs: list[subprocess.Popen] = []
    logs = []

    def start(*args: str) -> None:
        log = open(folder / f"{args[0]}.log", "w")  # noqa: SIM115 - closed at teardown
        logs.append(log)
        procs.append(subprocess.Popen([_dask_cli(), *args], stdout=log,
                                      stderr=subprocess.STDOUT, env=env(), cwd=folder))

    try:
        start("scheduler", "--port", "0", "--dashboard-address", ":0",
              "--scheduler-file", str(sched_file))
        deadline = time.monotonic() + 60
        while not sched_file.exists():
            assert procs[0].poll() is None, (folder / "scheduler.log").read_text()
            assert time.monotonic() < deadline, "the dask scheduler did not start"
            time.sleep(0.1)
        address = json.loads(sched_file.read_text())["address"]
        start("worker", address, "--nworkers", "1", "--nthreads", "1",
              "--dashboard-address", ":0")
        with distributed.Client(address, timeout=30) as client:
            client.wait_for_workers(1, timeout=60)
        yield address
    finally:
        for p in reversed(procs):  # the worker first, then the scheduler
            p.terminate()
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        for log in logs:
            log.close()


MASSES = "params.m = [0.35, 0.49, 0.65, 0.8]"
"""The example's mass axis; the one-slot and Dask runs take its heaviest mass alone."""

SEEDS = "seed = [1, 2]"
"""The example's seed axis; the one-slot and Dask runs take its second seed alone."""


@pytest.fixture(scope="module")
def example_runs(small_example, dask_cluster, tmp_path_factory):
    """The small example with --jobs 2, and its scenario of the heaviest mass (whose
    [[include]] adds a criterion) and second seed with --jobs 1 and on the Dask cluster:
    {name: out dir}. A scenario's result is a function of the matrix and its seed alone, so
    one of the eight shows whether one slot, two slots and Dask agree; all eight would triple
    the cost."""
    base = tmp_path_factory.mktemp("runs")
    step_summary = base / "step_summary.md"
    step_summary.write_text("earlier step\n")
    text = small_example.read_text()
    assert MASSES in text and SEEDS in text, "the example's axes changed: update MASSES, SEEDS"
    heaviest = base / "heaviest.toml"
    heaviest.write_text(text.replace(MASSES, "params.m = [0.8]").replace(SEEDS, "seed = [2]"))
    runs = {"jobs2": (small_example, "--jobs", "2"), "jobs1": (heaviest, "--jobs", "1"),
            "dask": (heaviest, "--scheduler", dask_cluster)}
    out = {}
    for name, (matrix_file, *args) in runs.items():
        folder = base / name
        extra = {"GITHUB_STEP_SUMMARY": str(step_summary)} if name == "jobs2" else {}
        done = pilead("batch", str(matrix_file), *args, "--out", str(folder), "--log",
                      "summary", **extra)
        assert done.returncode == 0, done.stderr
        out[name] = folder
    out["step_summary"] = step_summary
    return out


ORDER_FIELDS = ("index", "folder", "result_json", "log_file", "stderr_log")
"""Fields of a scenario summary that follow from its place in the matrix (the heaviest mass's
second seed is scenario 0 alone, 7 in the whole example)."""


def _comparable(out: Path) -> tuple[dict[str, dict], dict[str, dict]]:
    """A batch's scenario summaries and result JSONs by id, without what differs run to
    run or with the scenario's place in its matrix."""
    data = summary(out)
    scen = {s["id"]: {k: v for k, v in s.items()
                      if k not in scenario.VARYING_FIELDS + ORDER_FIELDS}
            for s in data["scenarios"]}
    results = {}
    for s in data["scenarios"]:
        r = json.loads((out / s["result_json"]).read_text())
        r.pop("session")  # id, start and wall time of the session
        results[s["id"]] = r
    return scen, results


@pytest.mark.slow
def test_example_same_results_on_one_slot_two_slots_and_dask(example_runs):
    scen1, res1 = _comparable(example_runs["jobs1"])
    scen2, res2 = _comparable(example_runs["jobs2"])
    scen3, res3 = _comparable(example_runs["dask"])
    assert len(scen2) == 8 and list(scen1) == list(scen3) == ["m=0.8,seed=2"]
    assert all(s["status"] == "pass" for s in scen2.values()), [s["reason"] for s in
                                                                 scen2.values()]
    assert scen1 == scen3 == {k: scen2[k] for k in scen1}
    assert res1 == res3 == {k: res2[k] for k in res1}
    assert scen1["m=0.8,seed=2"]["criteria"][-1]["criterion"] == "Kp < 450"  # the include's
    # the noise seed is the scenario's: seeds 1 and 2 of one mass differ, the masses too
    assert res2["m=0.49,seed=1"]["Kp"] != res2["m=0.49,seed=2"]["Kp"]
    assert res2["m=0.35,seed=1"]["Ti"] != res2["m=0.8,seed=1"]["Ti"]
    d = summary(example_runs["dask"])
    assert d["executor"].startswith("Dask tcp://") and d["exit_code"] == 0
    # on Dask the slots live in the worker's process, not in the batch command's
    assert {s["worker"] for s in d["scenarios"]} != {s["worker"] for s in
                                                      summary(example_runs["jobs1"])["scenarios"]}


@pytest.mark.slow
def test_example_reports(example_runs):
    out = example_runs["jobs2"]
    data = summary(out)
    assert data["counts"] == {"scenarios": 8, "passed": 8, "failed": 0, "errors": 0}
    for s in data["scenarios"]:
        assert (out / s["log_file"]).name == "session.mcap"
        assert all(c["passed"] and c["value"] is not None for c in s["criteria"])
    rows = (out / "summary.csv").read_text().splitlines()
    assert rows[0].startswith("id,status,error_kind,procedure,plant,seed,axis.m,axis.seed,Ti")
    assert len(rows) == 9
    md = (out / "summary.md").read_text()
    assert "| m=0.8,seed=2 | ✅ pass |" in md
    assert example_runs["step_summary"].read_text() == "earlier step\n" + md + "\n"
    assert "| Kp [V/m] |" in md and "| Ku [V/m] |" in md  # one plant: the unit in the header
    # the margins measured on each loop, in every report; report.html links each session's
    assert "lead_pm_deg" in rows[0] and "| pm PI / PI-Lead [deg] |" in md
    assert all(s["values"]["lead_pm_deg"] > s["values"]["pi_pm_deg"] for s in data["scenarios"])
    page = (out / "report.html").read_text()
    for s in data["scenarios"]:
        link = f'{s["folder"]}/report.html'
        assert f'<a href="{link}">' in page and (out / link).is_file()


@pytest.mark.slow
def test_a_finished_scenario_whose_summary_was_lost_is_judged_from_its_result(
        example_runs, small_example):
    """A Dask scheduler that died took the summaries of scenarios that had finished: their
    result.json is complete, and they are judged from it, not reported as crashed."""
    out = example_runs["jobs2"]
    spec = matrix.load(small_example, out=out).scenarios[0]
    kept = next(s for s in summary(out)["scenarios"] if s["id"] == spec.id)
    lost = scenario.error_summary(spec, "crash", "the connection to the Dask scheduler was "
                                  "lost: FutureCancelledError")
    assert (lost["status"], lost["error_kind"]) == (kept["status"], None) == ("pass", None)
    assert lost["criteria"] == kept["criteria"] and lost["values"] == kept["values"]
    assert lost["result_json"] == kept["result_json"] and "judged from its result.json" in \
        lost["reason"] and "scheduler was lost" in lost["reason"]
    never = scenario.error_summary(dataclasses.replace(spec, id="never-ran"), "crash", "lost")
    assert never["status"] == "error" and never["result_json"] is None


@pytest.mark.slow
def test_a_summary_of_plants_in_different_units_gives_each_gain_its_unit(example_runs):
    data = summary(example_runs["jobs2"])
    rotary = data["scenarios"][0]
    rotary["gain_unit"] = "V/rad"
    md = reports.markdown(data)
    assert "| Kp | M [%] | Ku |" in md and "V/m]" not in md
    kp, ku = rotary["values"]["Kp"], rotary["values"]["Ku"]
    assert f"| {kp:.4g} V/rad |" in md and f"| {ku:.4g} V/rad |" in md
    assert md.count(" V/m |") == 2 * (len(data["scenarios"]) - 1)


def _junit_matches(out: Path) -> None:
    from junitparser import Error, Failure, JUnitXml

    data = summary(out)
    xml = JUnitXml.fromfile(str(out / "junit.xml"))
    suites = list(xml)
    assert len(suites) == 1
    suite = suites[0]
    c = data["counts"]
    assert (suite.tests, suite.failures, suite.errors) == (c["scenarios"], c["failed"],
                                                           c["errors"])
    assert (xml.tests, xml.failures, xml.errors) == (c["scenarios"], c["failed"], c["errors"])
    cases = list(suite)
    assert [case.name for case in cases] == [s["id"] for s in data["scenarios"]]
    for case, s in zip(cases, data["scenarios"], strict=True):
        kinds = [type(r) for r in case.result]
        assert kinds == {"pass": [], "fail": [Failure], "error": [Error]}[s["status"]]
        if s["error_kind"] == "interrupted" and not (s["stderr_log"] or s["log_file"]
                                                     or s["result_json"]):
            continue  # stopped before it began: nothing to attach
        assert "[[ATTACHMENT|" in case.system_out
        attached = Path(case.system_out.split("[[ATTACHMENT|")[1].split("]]")[0])
        assert (attached if attached.is_absolute() else ROOT / attached).is_file()


@pytest.mark.slow
def test_junit_counts_match_the_summary(example_runs):
    for name in ("jobs1", "jobs2", "dask"):
        _junit_matches(example_runs[name])


@pytest.mark.slow
def test_result_schema_knows_every_path_of_a_real_result(example_runs):
    """The criteria's schema of the result JSON (pilead_fmi.schema) against a real result:
    every leaf of it is a path a criterion may read."""
    out = example_runs["jobs1"]
    first = summary(out)["scenarios"][0]
    result = json.loads((out / first["result_json"]).read_text())

    def leaves(node, path):
        if isinstance(node, dict):
            for k, v in node.items():
                if path in ("settings", "plant.start_values"):
                    return
                yield from leaves(v, f"{path}.{k}" if path else k)
        elif isinstance(node, list):
            for i, v in enumerate(node):
                yield from leaves(v, f"{path}[{i}]")
        else:
            yield path, node

    seen = 0
    for path, value in leaves(result, ""):
        if value is None:
            continue
        bound = json.dumps(value) if isinstance(value, str | bool) else "0"
        op = "==" if isinstance(value, str | bool) else ">="
        criteria.check_criterion(criteria.parse_criterion(f"{path} {op} {bound}"), "both")
        seen += 1
    assert seen > 300


# -- a crash, a hang, an exception and a failed criterion --------------------------------------


def faults_matrix(folder: Path, faulty: Path, good_only: bool = False) -> Path:
    """Six scenarios in one slot, in this order: a good one, a segfault, a good one, a hang,
    an FMU error, and a good one whose criterion fails (``good_only``: the first alone)."""
    wiring = (f'fmu = "{faulty}", input = "u", output = "y", disturbance = "d", '
              'travel = [-1.0, 1.0], settings = {kp0 = 100.0}')
    text = f"""
[scenario]
procedure = "zn"
log = "summary"
criteria = ["zn.Ku > 0"]
[scenario.settings]
periods = 6
min_duration = 0.4
max_duration = 3.0
step_duration = 0.6
refine = 0.05
robustness = "off"

[matrix]
case = [
  {{name = "good1"}},
  {{name = "crash", {wiring}, params = {{crash_time = 0.2}}}},
  {{name = "good2"}},
  {{name = "hang", {wiring}, params = {{hang_time = 0.2}}}},
  {{name = "fail", {wiring}, params = {{fail_time = 0.2}}}},
  {{name = "good3"}},
]

[[include]]
case = "good3"
criteria = ["zn.Ku < 1"]
"""
    if good_only:
        text = text[:text.index("[matrix]")] + '[matrix]\ncase = [{name = "good1"}]\n'
    path = folder / ("good.toml" if good_only else "faults.toml")
    path.write_text(text)
    return path


def timeout_for_this_machine(folder: Path, faulty: Path) -> float:
    """A --timeout the good scenarios pass on this machine as loaded as it is now: three
    times a good scenario's wall time, run alone first, and at least 5 s (a fixed 5 s
    failed on a machine shared by other work)."""
    out = folder / "alone"
    done = pilead("batch", str(faults_matrix(folder, faulty, good_only=True)), "--jobs", "1",
                  "--out", str(out))
    assert done.returncode == 0, done.stderr
    (alone,) = summary(out)["scenarios"]
    return float(max(5, math.ceil(3 * alone["wall_time"])))


@pytest.mark.slow
def test_segfault_hang_and_error_cost_one_scenario_each(faulty, tmp_path):
    out = tmp_path / "out"
    timeout = timeout_for_this_machine(tmp_path, faulty)
    done = pilead("batch", str(faults_matrix(tmp_path, faulty)), "--jobs", "1", "--timeout",
                  f"{timeout:g}", "--out", str(out))
    assert done.returncode == 3, done.stderr
    data = summary(out)
    s = {x["id"].split("=")[1]: x for x in data["scenarios"]}
    assert list(s) == ["good1", "crash", "good2", "hang", "fail", "good3"]  # each once
    assert (s["crash"]["status"], s["crash"]["error_kind"]) == ("error", "crash")
    assert "SIGSEGV" in s["crash"]["reason"]
    assert "Segmentation fault" in (out / s["crash"]["stderr_log"]).read_text()
    assert (s["hang"]["status"], s["hang"]["error_kind"]) == ("error", "timeout")
    assert f"timed out after {timeout:g} s" in s["hang"]["reason"]
    assert timeout <= s["hang"]["wall_time"] < timeout + 10
    assert "in run" in s["hang"]["stderr_tail"]  # where it hung, from faulthandler
    assert (s["fail"]["status"], s["fail"]["error_kind"]) == ("error", "exception")
    assert "simulated failure at t = 0.2 s" in s["fail"]["reason"]
    assert s["good1"]["status"] == s["good2"]["status"] == "pass"
    assert s["good3"]["status"] == "fail"
    assert s["good3"]["criteria"][1]["passed"] is False
    assert s["good3"]["reason"].startswith("zn.Ku = ")
    for name in ("good1", "good2", "good3"):
        assert (out / s[name]["result_json"]).is_file()
        assert s[name]["values"]["Ku"] > 0
    # one slot: the crash ended its process, the hang's was killed, each time a fresh one
    assert s["good1"]["process"] == s["crash"]["process"] != s["good2"]["process"]
    assert s["good2"]["process"] == s["hang"]["process"] != s["fail"]["process"]
    assert s["fail"]["process"] == s["good3"]["process"]
    assert data["counts"] == {"scenarios": 6, "passed": 2, "failed": 1, "errors": 3}
    _junit_matches(out)
    assert "error: case=crash: crashed: its process died of SIGSEGV" in done.stderr


@pytest.mark.slow
def test_a_failed_criterion_exits_1(tmp_path):
    m = tmp_path / "m.toml"
    m.write_text(f'[scenario]\nprocedure = "zn"\nlog = "off"\ncriteria = ["zn.Ku < 1", '
                 f'"zn.Tu > 0"]\n{SHORT_SETTINGS}')
    done = pilead("batch", str(m), "--out", str(tmp_path / "out"), "--json")
    assert done.returncode == 1, done.stderr
    data = json.loads(done.stdout)
    (s,) = data["scenarios"]
    assert s["id"] == "scenario" and s["status"] == "fail"
    assert [c["passed"] for c in s["criteria"]] == [False, True]
    assert s["criteria"][0]["value"] == s["values"]["Ku"]
    assert s["result_json"] == "scenario/result.json" and s["log_file"] is None


# -- bad matrix files, found where the scenarios run ------------------------------------------


@pytest.mark.slow
def test_bad_matrix_from_the_command_line_runs_nothing(tmp_path):
    """Settings and FMU variables are checked where the scenarios run, still before any."""
    path = bad(tmp_path, "x_ref = 0.009", "x_ref = 0.009\nti_factr = 1.3")
    with path.open("a") as f:
        f.write("\n[[include]]\nparams.mass = 1.0\n")
    out = tmp_path / "out"
    done = pilead("batch", str(path), "--out", str(out))
    assert done.returncode == 2
    (line,) = done.stderr.splitlines()  # one line, no traceback
    assert line.startswith("pilead-fmi batch: error: bad.toml:8: scenario.settings.ti_factr: "
                           "unknown setting 'ti_factr': did you mean 'ti_factor'? known are ")
    assert line.endswith(" (and 1 more problem after it)")  # the include's params.mass
    assert not out.exists()
    path.write_text(BASE + "\n[[include]]\nparams.mass = 1.0\n")
    done = pilead("batch", str(path), "--out", str(out))
    assert done.returncode == 2
    assert "bad.toml:14: include[0].params.mass: vcm_actuator-fmi2.fmu has no parameter " \
           "'mass' to set" in done.stderr
    assert not out.exists()


@pytest.mark.slow
def test_the_wiring_the_plant_refuses_is_refused_before_anything_runs(actuator, tmp_path):
    """The matrix check and the plant share one rule set (wiring.check_wiring): a Boolean
    output used to pass the check, then fail in its scenario with exit 3."""
    path = tmp_path / "m.toml"
    path.write_text(f'[scenario]\nfmu = "{actuator}"\ninput = "u"\noutput = "contact"\n'
                    'procedure = "zn"\n[scenario.settings]\nkp0 = 300.0\n'
                    'kp_range = [2.0, 1.0]\n')
    found = {field: message for _, field, message, _ in
             validate.check_specs(matrix.load(path).scenarios)}
    assert found["settings.kp_range"].startswith("2 to 1 is empty or does not contain 1")
    assert found["output"].endswith("'contact' is Boolean, but the output must be Float64 "
                                    "(Real): pick another variable")
    out = tmp_path / "out"
    done = pilead("batch", str(path), "--out", str(out))
    assert done.returncode == 2, done.stderr
    (line,) = done.stderr.splitlines()
    assert line == ("pilead-fmi batch: error: m.toml:4: scenario.output: vcm_actuator-fmi2.fmu: "
                    "'contact' is Boolean, but the output must be Float64 (Real): pick another "
                    "variable (and 1 more problem after it)")
    assert not out.exists()


# -- the pieces ----------------------------------------------------------------------------


def test_exit_codes():
    def s(status: str) -> dict:
        return {"status": status}

    assert reports.exit_code([s("pass"), s("pass")]) == 0
    assert reports.exit_code([s("pass"), s("fail")]) == 1
    assert reports.exit_code([s("fail"), s("error")]) == 3


def test_vendor_fmu_travels_by_content(faulty, tmp_path, monkeypatch):
    """A worker without the file gets it from the bytes sent with the scenario, keyed by
    sha256 (the Dask executor scatters them once)."""
    from pilead_fmi.cache import sha256_file

    monkeypatch.setenv("PILEAD_FMI_CACHE", str(tmp_path / "worker-cache"))  # a fresh worker
    sha = sha256_file(faulty)
    gone = PlantSpec(fmu=str(tmp_path / "gone"), input="u", output="y")
    spec = matrix.ScenarioSpec(id="x", index=0, procedure="zn", plant=gone, fmu_sha256=sha,
                               fmu_name="drive.fmu")
    with pytest.raises(CannotFinish, match="not on this machine"):
        scenario.materialize(spec, None)
    with pytest.raises(CannotFinish, match="damaged"):
        scenario.materialize(spec, b"not the FMU")
    local = scenario.materialize(spec, faulty.read_bytes())
    there = Path(local.plant.fmu)
    assert there.name == "drive.fmu" and sha256_file(there) == sha
    assert scenario.materialize(spec, None).plant.fmu == local.plant.fmu  # the cache answers
    here = dataclasses.replace(spec, plant=dataclasses.replace(gone, fmu=str(faulty)))
    assert scenario.materialize(here, None) == here  # the same file where it is: used as it is


def test_progress_line():
    import io

    p = executors.BatchProgress(8, 2, stream=io.StringIO(), enabled=False)
    spec = matrix.ScenarioSpec(id="x", index=0, procedure="zn")
    p.started(spec)
    p.started(spec)
    p.finished({"status": "fail"})
    line = p.line()
    assert "1/8 done, 1 failed, 0 errors, 1 running" in line and "s left" in line
    p.close()


@pytest.mark.slow
def test_dask_vendor_fmu_travels_by_content(dask_cluster, faulty, tmp_path):
    """On the cluster, a vendor FMU the worker cannot see by path arrives as bytes."""
    from pilead_fmi.cache import cache_root

    drive = tmp_path / "client-only" / "drive.fmu"
    drive.parent.mkdir()
    shutil.copy(faulty, drive)
    path = tmp_path / "m.toml"
    path.write_text('[scenario]\nfmu = "client-only/drive.fmu"\ninput = "u"\noutput = "y"\n'
                    'travel = [-1.0, 1.0]\nprocedure = "zn"\nlog = "off"\n'
                    '[scenario.params]\nfail_time = 0.2\n[scenario.settings]\nkp0 = 100.0\n')
    m = matrix.load(path, out=tmp_path / "out")
    executor = executors.DaskExecutor(dask_cluster, m.fmus)  # scatters the bytes
    drive.unlink()  # from here on only its content exists
    try:
        report = batch.run_matrix(m, executor, "Dask")
    finally:
        executor.close()
    (s,) = report["scenarios"]
    assert s["status"] == "error" and "drive.fmu" in s["reason"]
    assert "simulated failure at t = 0.2 s" in s["reason"]  # the FMU ran on the worker
    sha = m.scenarios[0].fmu_sha256
    assert (cache_root() / "content" / sha[:24] / "drive.fmu").is_file()


@pytest.mark.slow
def test_a_stopped_dask_batch_counts_what_finished(dask_cluster, tmp_path):
    """After SIGTERM the reports held 2 finished scenarios while 4 folders held a completed
    result: the scenario running on the worker went on after the reports. Now the worker's
    busy slot is stopped too, and the reports count exactly what the folders hold."""
    path = tmp_path / "m.toml"
    # Each scenario's session lasts a few seconds (its robustness run is most of it), so
    # that one is caught inside it: with robustness off, the zn of a faster search ended
    # within the 0.5 s the test waits for, and the batch finished before its SIGTERM.
    path.write_text('[scenario]\nprocedure = "zn"\nfmu = "linear_servo"\nlog = "summary"\n'
                    '[scenario.settings]\nkp0 = 300\nrobustness = "quick"\n'
                    "[matrix]\nseed = [1, 2, 3, 4, 5, 6]\n")
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "pilead_fmi.cli", "batch", str(path),
                             "--scheduler", dask_cluster, "--out", str(out)],
                            stderr=subprocess.PIPE, text=True, env=env(), cwd=ROOT)

    def completed() -> set[str]:
        done = set()
        for f in out.glob("*/result.json"):
            try:
                if json.loads(f.read_text()).get("completed"):
                    done.add(f.parent.name)
            except ValueError:  # being written
                pass
        return done

    def running() -> set[str]:  # folders of scenarios inside their session for 0.5 s
        return {f.name for f in out.glob("seed=*") if f.name not in completed()
                and time.time() - f.stat().st_mtime > 0.5}

    deadline = time.monotonic() + 180
    while (len(completed()) < 2 or not running()) and time.monotonic() < deadline \
            and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143 and "Traceback" not in err, err
    time.sleep(3.0)  # anything still running on the worker would finish by now
    scenarios = summary(out)["scenarios"]
    told = {s["id"] for s in scenarios if s["status"] in ("pass", "fail")}
    assert told == completed(), (told, completed())
    cut = [s for s in scenarios if s["error_kind"] == "interrupted"]
    assert cut and len(told) + len(cut) == 6
    # the one running on the worker was stopped as a tune is, not killed: its result kept
    kept = [json.loads((out / s["result_json"]).read_text()) for s in cut if s["result_json"]]
    assert kept and all(r["completed"] is False for r in kept)
    counted = re.search(r"the reports hold the (\d+) scenarios that finished", err)
    assert counted and int(counted.group(1)) == len(told)


# -- an interrupted batch keeps what finished -------------------------------------------------


def stop_matrix(folder: Path, faulty: Path) -> Path:
    """Three scenarios in one slot: an FMU error (quick), then two that hang."""
    wiring = (f'fmu = "{faulty}", input = "u", output = "y", travel = [-1.0, 1.0], '
              'settings = {kp0 = 100.0}')
    path = folder / "stop.toml"
    path.write_text(f"""
[scenario]
procedure = "zn"
log = "summary"

[matrix]
case = [
  {{name = "fail", {wiring}, params = {{fail_time = 0.2, chatter = 1}}}},
  {{name = "hang1", {wiring}, params = {{hang_time = 0.2}}}},
  {{name = "hang2", {wiring}, params = {{hang_time = 0.2}}}},
]
""")
    return path


@pytest.mark.slow
@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_an_interrupted_batch_writes_its_reports(faulty, tmp_path, sig, code):
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "pilead_fmi.cli", "batch",
                             str(stop_matrix(tmp_path, faulty)), "--jobs", "1", "--out",
                             str(out), "--timeout", "300"], stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not (out / "case=hang1").is_dir() and time.monotonic() < deadline \
            and proc.poll() is None:
        time.sleep(0.2)
    time.sleep(1.0)  # hang1 is inside its hung doStep
    proc.send_signal(sig)
    try:
        _, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise
    assert proc.returncode == code, err
    assert "Traceback" not in err
    data = summary(out)
    s = {x["id"].split("=")[1]: x for x in data["scenarios"]}
    assert (s["fail"]["status"], s["fail"]["error_kind"]) == ("error", "exception")
    for name in ("hang1", "hang2"):
        assert (s[name]["status"], s[name]["error_kind"]) == ("error", "interrupted")
    assert data["interrupted"] is True and data["exit_code"] == code
    _junit_matches(out)  # valid XML, though the FMU printed colour codes


@pytest.mark.slow
def test_a_scheduler_address_is_checked_and_a_silent_one_times_out(tmp_path):
    import socket
    import threading

    done = pilead("batch", str(EXAMPLE), "--scheduler", "not-an-address")
    assert done.returncode == 2 and "no scheduler address" in done.stderr
    # A server that accepts and never answers (an HTTP server on the port does so to dask).
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen()
    held = []
    threading.Thread(target=lambda: held.append(server.accept()), daemon=True).start()
    done = pilead("batch", str(EXAMPLE), "--scheduler",
                  f"tcp://127.0.0.1:{server.getsockname()[1]}", "--connect-timeout", "2",
                  "--out", str(tmp_path / "out"))
    server.close()
    assert done.returncode == 3 and "cannot reach the Dask scheduler" in done.stderr
    assert "Traceback" not in done.stderr


def test_an_interrupted_batchs_running_scenario_keeps_its_result(tmp_path):
    """The scenario running when the batch is stopped gets a result.json with completed:
    false and a finished log, as an interrupted tune does."""
    path = tmp_path / "m.toml"
    path.write_text('[scenario]\nprocedure = "pilead"\nfmu = "linear_servo"\nlog = "full"\n'
                    '[scenario.settings]\nkp0 = 300\n[matrix]\nseed = [1, 2]\n')
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "pilead_fmi.cli", "batch", str(path),
                             "--out", str(out)], stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not list(out.glob("*/session.mcap")) and time.monotonic() < deadline \
            and proc.poll() is None:
        time.sleep(0.1)
    time.sleep(1.0)  # inside its first experiments
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "Traceback" not in err, err
    first = next(s for s in summary(out)["scenarios"] if s["index"] == 0)
    assert first["error_kind"] == "interrupted" and first["result_json"], first
    kept = json.loads((out / first["result_json"]).read_text())
    assert kept["completed"] is False
    read_session(next((out / first["id"]).glob("session.mcap")))  # its footer written
