"""The matrix language, with no process started: expansion, groups, include and exclude,
the criteria and their check against the result's layout, and bad matrix files named by key
and line. What runs the scenarios is tested in test_batch.py."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from pilead_fmi.batch import criteria, matrix, validate
from pilead_fmi.batch.toml_lines import TomlLines
from pilead_fmi.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "matrix.toml"


def test_a_slot_imports_the_scenario_not_the_command_and_every_public_name_resolves():
    """The package's names load on first use: a slot's child, which starts before every
    batch's first scenario, imports its own modules, not the reports and executors."""
    code = ("import sys\n"
            "from pilead_fmi.batch.slots import slot_main\n"
            "from pilead_fmi.batch import scenario, validate\n"
            "heavy = ('command', 'executors', 'reports')\n"
            "print([m for m in heavy if f'pilead_fmi.batch.{m}' in sys.modules])\n"
            "import pilead_fmi.batch as b\n"
            "print(all(getattr(b, name) is not None for name in b.__all__))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True)
    assert done.stdout.split("\n")[:2] == ["[]", "True"]


def test_example_matrix_has_eight_scenarios_of_mass_and_seed():
    m = matrix.load(EXAMPLE)
    assert [s.id for s in m.scenarios] == [f"m={m_},seed={s}" for m_ in (0.35, 0.49, 0.65, 0.8)
                                           for s in (1, 2)]
    assert {s.seed for s in m.scenarios} == {1, 2}
    assert all(s.procedure == "both" and s.plant.model == "vcm_actuator" for s in m.scenarios)
    heavy = [s for s in m.scenarios if s.plant.params["m"] == 0.8]
    assert all(len(s.criteria) == len(m.scenarios[0].criteria) + 1 for s in heavy)


# -- bad matrix files ------------------------------------------------------------------------

BASE = """[scenario]
procedure = "both"
criteria = [
  "M in [30, 40]",
]
[scenario.settings]
x_ref = 0.009

[matrix]
params.m = [0.35, 0.49]
seed = [1, 2]
"""


def bad(tmp_path: Path, old: str, new: str) -> Path:
    assert old in BASE
    path = tmp_path / "bad.toml"
    path.write_text(BASE.replace(old, new, 1))
    return path


@pytest.mark.parametrize("old,new,message", [
    ('procedure = "both"', 'procedur = "both"',
     "bad.toml:2: scenario.procedur: unknown key 'procedur': did you mean 'procedure'?"),
    ("seed = [1, 2]", 'seed = [1, "2"]',
     "bad.toml:11: matrix.seed[1]: expected a non-negative integer, got a string ('2')"),
    ("seed = [1, 2]", "seed = []",
     "bad.toml:11: matrix.seed: this axis expands to nothing"),
    ('"M in [30, 40]",', '"M in [30, 40]",\n  "evaluation[controller=PI-Lead,x_ref=0.01]'
     '.metrics.overshot <= 25",',
     "bad.toml:5: scenario.criteria[1]: evaluation[...].metrics has no 'overshot': did you "
     "mean 'overshoot'?"),
    ('procedure = "both"', 'procedure = "zn"',
     "bad.toml:4: scenario.criteria[0]: a zn scenario's result has no 'M'"),
    ('"M in [30, 40]",', '"evaluation[controller=PID-Lead].verdict == \\"none\\"",',
     "bad.toml:4: scenario.criteria[0]: a both scenario evaluates PI, PI-Lead, PID, not "
     "'PID-Lead'"),
    ('"M in [30, 40]",', '"M ~ 35",', "bad.toml:4: scenario.criteria[0]: no comparison in"),
    ('"M in [30, 40]",', '"M in [40, 30]",', "'in' needs [LO, HI] with LO <= HI"),
    ('"M in [30, 40]",', '"kp_scan.M > 1",', "kp_scan is a list: select an element"),
    ("seed = [1, 2]", "seed = [1, 2]\n\n[[exclude]]\nseed = 3",
     "bad.toml:14: exclude[0].seed: 3 is not a value of the axis seed: it has 1, 2"),
    ("seed = [1, 2]", "seed = [1, 2]\n\n[[exclude]]\nmass = 3",
     "bad.toml:14: exclude[0].mass: 'mass' is not a [matrix] axis"),
    ("x_ref = 0.009", 'x_ref = "0.009"',
     "bad.toml:7: scenario.settings.x_ref: expected a number or an array of numbers"),
    ("x_ref = 0.009", "x_ref = 0.009\nseed = 3",
     "bad.toml:8: scenario.settings.seed: the noise seed is the scenario field seed"),
    ('procedure = "both"', 'fmu = "drives/missing.fmu"',
     "bad.toml:2: scenario.fmu: FMU 'drives/missing.fmu' not found"),
    ('procedure = "both"', 'input = "u"',
     "bad.toml:2: scenario.input: vcm_actuator is a built-in plant with its own wiring"),
    ("[matrix]", "[matrx]", "bad.toml:9: matrx: unknown key 'matrx': did you mean [matrix]?"),
    ("seed = [1, 2]", "seed = [1, 2]\nseed = 3", "bad.toml: not valid TOML: Cannot overwrite"),
])
def test_bad_matrix_names_key_and_line(tmp_path, old, new, message):
    with pytest.raises(InputError) as err:
        matrix.load(bad(tmp_path, old, new))
    assert message in str(err.value)
    assert "\n" not in str(err.value)


def test_analysis_settings_are_checked_before_anything_runs(tmp_path):
    """lowpass_hz = 0 passed the check and failed in its scenario as a LinAlgError."""
    m = matrix.load(bad(tmp_path, "seed = [1, 2]", "settings.analysis.lowpass_hz = [50, 0]"))
    found = validate.check_specs(m.scenarios)
    assert {(i, field) for i, field, _, _ in found} == {(1, "settings.analysis.lowpass_hz"),
                                                        (3, "settings.analysis.lowpass_hz")}
    assert all("must be a positive frequency in Hz (got 0)" in text for _, _, text, _ in found)


# -- the matrix language ----------------------------------------------------------------------


def test_include_exclude_groups_and_ids(tmp_path, faulty):
    path = tmp_path / "m.toml"
    path.write_text(f"""
[scenario]
procedure = "zn"
[scenario.settings]
zn_factor = 1.3

[matrix]
"params.m" = [0.4, 0.6]
plant = [
  {{name = "vcm"}},
  {{name = "faulty", fmu = "{faulty}", input = "u", output = "y", settings = {{kp0 = 100.0}}}},
]

[[exclude]]
params = {{m = 0.6}}
plant = "faulty"

[[include]]                  # matches: adds a criterion to both vcm scenarios
plant = "vcm"
criteria = ["zn.Ku > 0"]

[[include]]                  # a new value: a scenario of its own
params.m = 0.9
seed = 7

[[include]]
id = "slow-zn"
settings.zn_factor = 1.1
""")
    m = matrix.load(path)
    ids = [s.id for s in m.scenarios]
    assert ids == ["m=0.4,plant=vcm", "m=0.4,plant=faulty", "m=0.6,plant=vcm", "m=0.9",
                   "slow-zn"]
    by = {s.id: s for s in m.scenarios}
    assert [c.text for c in by["m=0.4,plant=vcm"].criteria] == ["zn.Ku > 0"]
    assert by["m=0.4,plant=faulty"].criteria == ()
    assert by["m=0.4,plant=faulty"].fmu_sha256 and by["m=0.4,plant=faulty"].plant.input == "u"
    assert dict(by["m=0.4,plant=faulty"].settings) == {"zn_factor": 1.3, "kp0": 100.0}
    assert (by["m=0.9"].seed, by["m=0.9"].plant.params) == (7, {"m": 0.9})
    assert dict(by["slow-zn"].settings) == {"zn_factor": 1.1} and by["slow-zn"].plant.params == {}
    assert m.fmus == {by["m=0.4,plant=faulty"].fmu_sha256: faulty.resolve()}
    # where each field came from, for the errors found where the scenarios run
    assert m.lines.line_of(m.place(4, "settings.zn_factor")) == path.read_text().splitlines(
    ).index("settings.zn_factor = 1.1") + 1


def test_scenarios_whose_short_ids_clash_get_exact_ones(tmp_path, faulty):
    """An id is a folder: two drives of one file name, or two values alike to 6 digits,
    must not share one (the second scenario's result overwrote the first's)."""
    for sub in ("a", "b"):
        (tmp_path / sub).mkdir()
        (tmp_path / sub / "drive.fmu").write_bytes(faulty.read_bytes())
    path = tmp_path / "m.toml"
    path.write_text("""
[scenario]
input = "u"
output = "y"
procedure = "zn"
settings.kp0 = 100.0
[matrix]
fmu = ["a/drive.fmu", "b/drive.fmu"]
settings.zn_factor = [1.25, 1.2500001, 1.5]
""")
    ids = [s.id for s in matrix.load(path).scenarios]
    assert ids == [f"fmu={d}_drive,zn_factor={z}" for d in "ab"
                   for z in ("1.25", "1.2500001", "1.5")]
    path.write_text(path.read_text() + '[[include]]\nid = "fmu=a_drive,zn_factor=1.5"\n'
                    'seed = 3\n')
    with pytest.raises(InputError, match=r"m.toml:11: include\[0\].id: a scenario "
                                         "'fmu=a_drive,zn_factor=1.5' already exists"):
        matrix.load(path)


def test_toml_lines_of_nested_keys():
    text = '''# comment
[a]
x = 1
y.z = [
  "one",   # a comment with "quotes" = 3
  """two
  lines""",
  {k = 1, m = [1, 2]},
]
[[b]]
c = {d = {e = 'x'}}
[[b]]
"q.r" = 2
[b.s]
t = 1
'''
    lines = TomlLines(text)
    assert lines.line_of(("a", "x")) == 3
    assert lines.line_of(("a", "y", "z", 0)) == 5
    assert lines.line_of(("a", "y", "z", 1)) == 6
    assert lines.line_of(("a", "y", "z", 2, "m")) == 8
    assert lines.line_of(("b", 0, "c", "d", "e")) == 11
    assert lines.line_of(("b", 1, "q.r")) == 13
    assert lines.line_of(("b", 1, "s", "t")) == 15
    assert lines.line_of(("b", 1, "nothing")) == 12


def test_criteria_select_and_compare():
    result = {"M": 35.0, "completed": True, "zn": {"Ku": 1300.0},
              "evaluation": [
                  {"controller": "PI", "x_ref": 0.01, "disturbance": False,
                   "metrics": {"overshoot": 35.0, "settling_time_5": 0.3}},
                  {"controller": "PI-Lead", "x_ref": 0.01, "disturbance": False,
                   "metrics": {"overshoot": 9.0, "settling_time_5": None}},
                  {"controller": "PI-Lead", "x_ref": 0.01, "disturbance": True,
                   "metrics": {"overshoot": 30.0, "settling_time_5": 0.4}}]}

    def ev(text: str) -> dict:
        c = criteria.parse_criterion(text)
        criteria.check_criterion(c, "both")
        return criteria.evaluate(c, result)

    assert ev("M in [30, 40]") == {"criterion": "M in [30, 40]", "passed": True, "value": 35.0,
                                   "message": "M = 35 in [30, 40]"}
    assert ev("M not in [30, 40]")["message"] == "M = 35 in [30, 40]"
    assert ev("completed == true")["passed"]
    one = ev("evaluation[controller=PI-Lead,x_ref=0.01,disturbance=false].metrics.overshoot "
             "<= 25")
    assert one["passed"] and one["value"] == 9.0
    both = ev("evaluation[controller=PI-Lead,x_ref=0.01].metrics.overshoot <= 25")
    assert not both["passed"] and both["value"] == [9.0, 30.0]  # each selected must hold
    assert "= 9, 30 > 25" in both["message"]
    null = ev("evaluation[controller=PI-Lead,disturbance=false].metrics.settling_time_5 < 1")
    assert not null["passed"] and "is null" in null["message"]
    assert ev("evaluation[-1].metrics.overshoot == 30")["passed"]
    assert not ev("evaluation[controller=PID].metrics.overshoot < 100")["passed"]
    assert ev("zn.Ku >= 1300")["passed"] and not ev("zn.Ku > 1300")["passed"]
    for text in ("Kp > 1e400", "Kp > nan"):  # TOML reads both as floats, neither is a bound
        with pytest.raises(criteria.CriterionError, match="'>' needs a number, got no finite"):
            criteria.parse_criterion(text)


# -- bounded and contained -------------------------------------------------------------------


def test_a_matrix_of_too_many_scenarios_is_refused_before_it_expands(tmp_path):
    axes = "\n".join(f"params.p{i} = [{', '.join(str(v) for v in range(10))}]"
                     for i in range(9))  # a thousand million scenarios
    path = tmp_path / "huge.toml"
    path.write_text(f'[scenario]\nprocedure = "zn"\n[matrix]\n{axes}\n')
    with pytest.raises(InputError, match="expand to 1000000000 scenarios, more than the 10000"):
        matrix.load(path)
    small = tmp_path / "small.toml"
    small.write_text('[scenario]\nprocedure = "zn"\n[matrix]\nseed = [1, 2, 3]\n')
    with pytest.raises(InputError, match="expand to 3 scenarios, more than the 2"):
        matrix.load(small, max_scenarios=2)


def test_scenario_folders_stay_inside_out(tmp_path):
    # An axis over a parameter whose name is a path: its label and values are both cleaned.
    path = tmp_path / "paths.toml"
    path.write_text('[scenario]\nprocedure = "zn"\n[matrix]\n'
                    '"params./tmp/evil" = [1.0, 2.0]\n'
                    'fmu = ["vcm_actuator"]\n')
    out = tmp_path / "out"
    m = matrix.load(path, out=out)
    for s in m.scenarios:
        assert "/" not in s.id and not s.id.startswith(".")
        assert (out / s.id).resolve().parent == out.resolve()


def test_modelica_names_booleans_and_the_wiring_fields(tmp_path, faulty):
    """A parameter's name is the rest of its key, dots and all, quoted or not: Modelica
    names (motor.J) can be set in CI; the wiring fields are PlantSpec's, by their names."""
    path = tmp_path / "m.toml"
    path.write_text(f'''
[scenario]
fmu = "{faulty}"
input = "u"
output = "y"
true_output = "y"
seed_param = "K"
u_range = [-10, 10]
procedure = "zn"
[scenario.params]
"plant.K" = 0.2
flag = true

[matrix]
params.motor.J = [1e-5, 2e-5]
''')
    m = matrix.load(path)
    assert [s.id for s in m.scenarios] == ["motor.J=1e-05", "motor.J=2e-05"]
    plant = m.scenarios[0].plant
    assert plant.params == {"plant.K": 0.2, "flag": True, "motor.J": 1e-5}
    assert (plant.true_output, plant.seed_param, plant.u_range) == ("y", "K", (-10.0, 10.0))
    found = validate.check_specs(m.scenarios)
    keys = {(field, about_key) for _, field, _, about_key in found}
    # K's declared [-1000, 1000] cannot take the noise seeds: the wiring's rules hold here too
    assert keys == {("params.plant.K", True), ("params.flag", True), ("params.motor.J", True),
                    ("seed_param", False)}
    lines = path.read_text().splitlines()
    assert m.lines.line_of(m.place(0, "params.plant.K")) == lines.index('"plant.K" = 0.2') + 1
    assert m.lines.line_of(m.place(1, "params.motor.J")[:-1]) == lines.index(
        "params.motor.J = [1e-5, 2e-5]") + 1


def test_a_vendor_fmu_needs_its_drives_range_or_a_gain(tmp_path, faulty):
    path = tmp_path / "m.toml"
    path.write_text(f'[scenario]\nfmu = "{faulty}"\ninput = "u"\noutput = "y"\n'
                    'procedure = "zn"\n')
    (found,) = validate.check_specs(matrix.load(path).scenarios)
    assert found[1] == "fmu" and "declares no range for its input 'u'" in found[2]
    assert "give u_range = [LO, HI] (the drive's limits) or settings.kp0" in found[2]
    path.write_text(path.read_text() + "u_range = [-10, 10]\n")
    assert validate.check_specs(matrix.load(path).scenarios) == []


@pytest.mark.parametrize("text,needle", [
    ('[scenario]\nprocedure = "zn"\n[matrix]\nseed = ' + "[" * 5000 + "1" + "]" * 5000 + "\n",
     "nested too deep to read"),
    ('[scenario]\nprocedure = "zn"\n[matrix]\n"params.' + "p" * 300 + '" = [1.0]\n',
     "more than a folder name may be"),
    ('[scenario]\nprocedure = "pilead"\n[matrix]\n"settings.compare_steps" = [['
     + ", ".join(f"{0.001 + k * 1e-5:.5f}" for k in range(120)) + "]]\n",
     "more than a folder name may be"),  # a value of 120 numbers in one id
], ids=["nested-5000-deep", "id-300-bytes", "long-axis"])
def test_deep_nesting_and_long_ids_are_refused_at_the_check(tmp_path, text, needle):
    path = tmp_path / "m.toml"
    path.write_text(text)
    with pytest.raises(InputError) as exc:
        matrix.load(path, out=tmp_path / "out")
    assert needle in str(exc.value) and "m.toml" in str(exc.value)
