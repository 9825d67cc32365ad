"""Build FMUs (FMI 2.0 and 3.0) from the C models in ``models/``.

A model is a folder with ``model.c`` (its equations and its table of variables, see
``models/common/pilead_model.h``). The builder compiles a small describer against
the model to read that table, writes each FMI version's ``modelDescription.xml``
from it, and compiles the model with the shared glue into the FMU's binary. FMUs are
cached under :func:`cache_root`, keyed by everything that goes into them.

Every FMU has the Co-Simulation interface; a model that implements the Model Exchange
part of the contract gets the Model Exchange interface too, in the same FMU and the same
binary (one file per model and version, as the Reference FMUs ship them): the importer
picks the interface, and an ME-only FMU is this one without its CoSimulation element.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import math
import os
import shlex
import shutil
import subprocess
import tempfile
import uuid
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import fmpy

from .builtin import MODELS
from .cache import cache_root, digest, locked
from .errors import InputError

log = logging.getLogger(__name__)

BUILTIN_MODELS = MODELS  # one list: the built-in profiles name the built-in models
FMI_VERSIONS = (2, 3)

# Portable, deterministic code: no host-specific instructions, no fused multiply-add
# (so FMI 2 and FMI 3 binaries, and different hosts, compute the same bits).
CFLAGS = (
    "-std=c99",
    "-O2",
    "-fPIC",
    "-ffp-contract=off",
    "-fno-fast-math",
    "-fvisibility=hidden",
    "-Wall",
    "-D_DEFAULT_SOURCE",
)

PLATFORM_DIR = {2: fmpy.platform, 3: fmpy.platform_tuple}


@dataclasses.dataclass(frozen=True)
class BuiltFmu:
    """An FMU file and whether this call compiled it (False: taken from the cache)."""

    model: str
    fmi_version: int
    path: Path
    built: bool


def models_root() -> Path:
    """The folder of the C models: inside the installed package, else the source tree."""
    here = Path(__file__).resolve().parent
    for candidate in (here / "models", here.parent / "models"):
        if (candidate / "common" / "pilead_model.h").is_file():
            return candidate
    raise InputError(f"the C models are missing from {here}: reinstall pilead-fmi")



def compiler() -> list[str]:
    """The C compiler: ``$CC``, else ``cc``."""
    cc = shlex.split(os.environ.get("CC", "") or "cc")
    if not cc or shutil.which(cc[0]) is None:
        raise InputError("no C compiler found: set CC or install gcc")
    return cc


@functools.cache
def _compiler_version(cc: tuple[str, ...]) -> str:
    done = subprocess.run([*cc, "--version"], capture_output=True, text=True)
    return done.stdout.strip()


def compiler_version() -> str:
    """The first line of the compiler's ``--version``, as recorded with a session."""
    return _compiler_version(tuple(compiler())).splitlines()[0]


def model_dir(model: str | os.PathLike) -> Path:
    """The source folder of a built-in model name or of a path to a model folder."""
    path = models_root() / str(model) if str(model) in BUILTIN_MODELS else Path(model)
    if not (path / "model.c").is_file():
        known = ", ".join(BUILTIN_MODELS)
        raise InputError(f"unknown model {model!r}: use one of {known} or a folder with model.c")
    return path.resolve()


def _sources(src: Path, fmi_version: int) -> list[Path]:
    common = models_root() / "common"
    glue = common / f"fmi{fmi_version}_glue.c"
    # every header of common/: the contract, the sensor, the parts the models share
    shared = [common / "fmu_core.c", *sorted(common.glob("*.h"))]
    return [glue, *shared, *sorted(src.glob("*.c")), *sorted(src.glob("*.h"))]


def _headers(fmi_version: int) -> list[Path]:
    code = Path(fmpy.__file__).parent / "c-code"
    return sorted(code.glob(f"fmi{fmi_version}*.h"))


def model_token(src: Path) -> str:
    """The GUID (FMI 2) and instantiation token (FMI 3): a hash of the model's own sources."""
    key = digest(sorted(src.glob("*.c")) + sorted(src.glob("*.h")))
    return "{" + str(uuid.UUID(key[:32])) + "}"


def _run(cmd: list[str], what: str, cwd: Path, logfile: Path) -> str:
    log.debug("%s", " ".join(cmd))
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=cwd)
    if done.returncode != 0:
        logfile.write_text(" ".join(cmd) + "\n\n" + done.stdout + done.stderr)
        said = (done.stderr or done.stdout).strip()
        first = next((ln for ln in said.splitlines() if "error" in ln), said)
        if not first:  # CC=false: a compiler that fails without a word
            first = (f"{cmd[0]} exited with status {done.returncode} and said nothing (is "
                     f"$CC a C compiler? CC={os.environ.get('CC', '')!r})")
        raise InputError(f"{what} failed: {first[:300]} (full log: {logfile})")
    return done.stdout


def build_fmu(model: str | os.PathLike = "vcm_actuator", fmi_version: int = 2,
              force: bool = False) -> BuiltFmu:
    """Build (or take from the cache) the FMI ``fmi_version`` co-simulation FMU of ``model``.

    Parameters
    ----------
    model : a built-in model name (``vcm_actuator``, ``linear_servo``) or a model folder.
    fmi_version : 2 or 3.
    force : compile even when the cache holds this FMU.
    """
    if fmi_version not in FMI_VERSIONS:
        raise InputError(f"unknown FMI version {fmi_version}: use 2 or 3")
    src = model_dir(model)
    name = src.name
    cc = compiler()
    sources = _sources(src, fmi_version)
    key = digest(sources + _headers(fmi_version) + [Path(__file__)],
                  _compiler_version(tuple(cc)), " ".join(CFLAGS), str(fmi_version))
    out = cache_root() / "fmu" / f"{name}-{key[:16]}"
    fmu = out / f"{name}-fmi{fmi_version}.fmu"
    if fmu.is_file() and not force:
        return BuiltFmu(name, fmi_version, fmu, False)
    with locked(out / f".fmi{fmi_version}.lock"):
        if fmu.is_file() and not force:  # another process built it while we waited
            return BuiltFmu(name, fmi_version, fmu, False)
        with tempfile.TemporaryDirectory(dir=out, prefix=".build-") as tmp:
            staged = _build_in(Path(tmp), src, name, fmi_version, cc, sources)
            os.replace(staged, fmu)
    log.info("built %s", fmu)
    return BuiltFmu(name, fmi_version, fmu, True)


def _build_in(tmp: Path, src: Path, name: str, fmi_version: int, cc: list[str],
              sources: list[Path]) -> Path:
    common = models_root() / "common"
    headers = Path(fmpy.__file__).parent / "c-code"
    model_c = [str(p) for p in sorted(src.glob("*.c"))]
    includes = ["-I", str(common), "-I", str(src), "-I", str(headers)]
    describer = tmp / "describe"
    # Beside the build's folder, which goes with the failure: the user reads it after.
    logfile = tmp.parent / f"build-fmi{fmi_version}.log"
    logfile.unlink(missing_ok=True)
    _run([*cc, *CFLAGS, *includes, str(common / "describe.c"), *model_c, "-lm",
          "-o", str(describer)], f"compiling the variable table of {name}", tmp, logfile)
    info = json.loads(_run([str(describer)], f"reading the variable table of {name}", tmp,
                           logfile))
    _check_table(info, name)
    info = _exported(info)

    token = model_token(src)
    root = tmp / "fmu"
    binary = root / "binaries" / PLATFORM_DIR[fmi_version] / (name + fmpy.sharedLibraryExtension)
    binary.parent.mkdir(parents=True)
    glue = [str(common / "fmu_core.c"), str(common / f"fmi{fmi_version}_glue.c")]
    _run([*cc, *CFLAGS, "-shared", *includes, f'-DMODEL_TOKEN="{token}"', *glue, *model_c,
          "-lm", "-o", str(binary)], f"compiling the FMI {fmi_version} binary of {name}", tmp,
         logfile)

    (root / "sources").mkdir()
    shipped = sources + _headers(fmi_version)
    for p in shipped:
        shutil.copy2(p, root / "sources" / p.name)
    c_files = [p.name for p in sources if p.suffix == ".c"]
    writer = _model_description_2 if fmi_version == 2 else _model_description_3
    _write_xml(writer(info, token, c_files), root / "modelDescription.xml")
    if fmi_version == 3:
        _write_xml(_build_description(name, token, c_files),
                   root / "sources" / "buildDescription.xml")

    staged = tmp / f"{name}.fmu"
    with zipfile.ZipFile(staged, "w", zipfile.ZIP_DEFLATED) as z:
        for p in sorted(root.rglob("*")):
            if p.is_file():
                z.write(p, p.relative_to(root).as_posix())
    return staged


def _check_table(info: dict, name: str) -> None:
    variables = info["variables"]
    if not variables or variables[0]["causality"] != "independent":
        raise InputError(f"model {name}: value reference 0 must be the independent variable time")
    names = [v["name"] for v in variables]
    if len(set(names)) != len(names):
        raise InputError(f"model {name}: variable names must be unique")
    for state, derivative in info["states"]:
        s, d = variables[state], variables[derivative]
        if d["name"] != "der_" + s["name"] or "real" not in (s["type"], d["type"]) or \
                d["variability"] != "continuous":
            raise InputError(f"model {name}: the derivative of state {s['name']} must be a "
                             f"continuous REAL called der_{s['name']}")
    for vr in info["event_indicators"]:
        if variables[vr]["causality"] != "local" or variables[vr]["type"] != "real":
            raise InputError(f"model {name}: event indicator {variables[vr]['name']} must be a "
                             "REAL LOCAL")


def _exported(info: dict) -> dict:
    """The table as the FMU shows it: each derivative named der(<state>), as Modelica and
    the FMI examples name them, and its state noted beside it."""
    variables = [dict(v) for v in info["variables"]]
    for state, derivative in info["states"]:
        variables[derivative]["name"] = f"der({variables[state]['name']})"
        variables[derivative]["derivative_of"] = state
    return {**info, "variables": variables}


def _write_xml(root: ET.Element, path: Path) -> None:
    tree = ET.ElementTree(root)
    ET.indent(tree)
    tree.write(path, encoding="UTF-8", xml_declaration=True)


def _fmt(x: float) -> str:
    x = float(x)
    if math.isinf(x):
        return "INF" if x > 0 else "-INF"  # xs:double spelling
    return repr(x)


def _units(info: dict) -> ET.Element:
    units = ET.Element("UnitDefinitions")
    for u in sorted({v["unit"] for v in info["variables"] if v["unit"]}):
        ET.SubElement(units, "Unit", name=u)
    return units


def _has_start(v: dict) -> bool:
    return v["causality"] in ("parameter", "input")


def _attrs(v: dict) -> dict[str, str]:
    a = {"name": v["name"], "valueReference": str(v["vr"]), "causality": v["causality"],
         "variability": v["variability"]}
    if v["description"]:
        a["description"] = v["description"]
    if v["causality"] == "parameter":
        a["initial"] = "exact"
    elif v["causality"] == "calculatedParameter":
        a["initial"] = "calculated"
    return a


def _type_attrs(v: dict, derivative: str | None = None) -> dict[str, str]:
    """The type element's attributes (FMI 2; in FMI 3 the variable's own): unit, range,
    start and, for a state derivative, ``derivative``, which references its state by index
    in FMI 2 and by value reference in FMI 3."""
    a: dict[str, str] = {}
    if v["type"] == "real":
        if v["unit"]:
            a["unit"] = v["unit"]
        if derivative is not None:
            a["derivative"] = derivative
        for bound in ("min", "max"):
            if v[bound] is not None:
                a[bound] = _fmt(v[bound])
    if _has_start(v):
        a["start"] = _fmt(v["start"]) if v["type"] == "real" else str(bool(v["start"])).lower()
    return a


def _initial_unknowns(info: dict) -> list[dict]:
    """Outputs, calculated parameters, and the derivatives (the states are outputs here)."""
    return [v for v in info["variables"]
            if v["causality"] in ("output", "calculatedParameter") or "derivative_of" in v]


def _derivative_ref(v: dict, fmi_version: int) -> str | None:
    if "derivative_of" not in v:
        return None
    return str(v["derivative_of"] + 1 if fmi_version == 2 else v["derivative_of"])


def _header_attrs(info: dict) -> dict[str, str]:
    from . import __version__

    return {"modelName": info["name"], "description": info["description"],
            "generationTool": f"pilead-fmi {__version__}", "variableNamingConvention": "flat"}


def _default_experiment(info: dict) -> ET.Element:
    return ET.Element("DefaultExperiment", startTime="0.0", stopTime=_fmt(info["stop_time"]),
                      stepSize=_fmt(info.get("step_size", 1e-4)))


def _variable_step(info: dict) -> str:
    """canHandleVariableCommunicationStepSize: false for a model that takes one step only."""
    return "false" if info.get("fixed_step") else "true"


def _model_description_2(info: dict, token: str, c_files: list[str]) -> ET.Element:
    root = ET.Element("fmiModelDescription", fmiVersion="2.0", guid=token,
                      numberOfEventIndicators=str(len(info["event_indicators"])),
                      **_header_attrs(info))
    interfaces = (("ModelExchange", {}),) if info["model_exchange"] else ()
    interfaces += (("CoSimulation",
                    {"canHandleVariableCommunicationStepSize": _variable_step(info)}),)
    for tag, attrs in interfaces:
        element = ET.SubElement(root, tag, modelIdentifier=info["name"],
                                canNotUseMemoryManagementFunctions="true", **attrs)
        files = ET.SubElement(element, "SourceFiles")
        for f in c_files:
            ET.SubElement(files, "File", name=f)
    root.append(_units(info))
    root.append(_default_experiment(info))
    mv = ET.SubElement(root, "ModelVariables")
    for v in info["variables"]:
        sv = ET.SubElement(mv, "ScalarVariable", **_attrs(v))
        ET.SubElement(sv, "Real" if v["type"] == "real" else "Boolean",
                      **_type_attrs(v, _derivative_ref(v, 2)))
    ms = ET.SubElement(root, "ModelStructure")
    outputs = ET.SubElement(ms, "Outputs")
    for v in info["variables"]:
        if v["causality"] == "output":
            ET.SubElement(outputs, "Unknown", index=str(v["vr"] + 1))  # 1-based in FMI 2
    if info["states"]:
        derivatives = ET.SubElement(ms, "Derivatives")
        for _, derivative in info["states"]:
            ET.SubElement(derivatives, "Unknown", index=str(derivative + 1))
    unknowns = ET.SubElement(ms, "InitialUnknowns")
    for v in _initial_unknowns(info):
        ET.SubElement(unknowns, "Unknown", index=str(v["vr"] + 1))
    return root


def _model_description_3(info: dict, token: str, c_files: list[str]) -> ET.Element:
    del c_files  # FMI 3 lists them in sources/buildDescription.xml
    root = ET.Element("fmiModelDescription", fmiVersion="3.0", instantiationToken=token,
                      **_header_attrs(info))
    if info["model_exchange"]:
        # The glue checks at every completed integrator step that the states are finite.
        ET.SubElement(root, "ModelExchange", modelIdentifier=info["name"],
                      needsCompletedIntegratorStep="true")
    ET.SubElement(root, "CoSimulation", modelIdentifier=info["name"],
                  canHandleVariableCommunicationStepSize=_variable_step(info), hasEventMode="false",
                  providesIntermediateUpdate="false")
    root.append(_units(info))
    root.append(_default_experiment(info))
    mv = ET.SubElement(root, "ModelVariables")
    for v in info["variables"]:
        tag = "Float64" if v["type"] == "real" else "Boolean"
        ET.SubElement(mv, tag, **_attrs(v), **_type_attrs(v, _derivative_ref(v, 3)))
    ms = ET.SubElement(root, "ModelStructure")
    for v in info["variables"]:
        if v["causality"] == "output":
            ET.SubElement(ms, "Output", valueReference=str(v["vr"]))
    for _, derivative in info["states"]:
        ET.SubElement(ms, "ContinuousStateDerivative", valueReference=str(derivative))
    for v in _initial_unknowns(info):
        ET.SubElement(ms, "InitialUnknown", valueReference=str(v["vr"]))
    for vr in info["event_indicators"]:
        ET.SubElement(ms, "EventIndicator", valueReference=str(vr))
    return root


def _build_description(name: str, token: str, c_files: list[str]) -> ET.Element:
    root = ET.Element("fmiBuildDescription", fmiVersion="3.0")
    config = ET.SubElement(root, "BuildConfiguration", modelIdentifier=name)
    files = ET.SubElement(config, "SourceFileSet", language="C99")
    for f in c_files:
        ET.SubElement(files, "SourceFile", name=f)
    ET.SubElement(files, "PreprocessorDefinition", name="MODEL_TOKEN", value=f'"{token}"')
    ET.SubElement(config, "Library", name="m")
    return root


def fmu_or_builtin(name: str) -> str:
    """An FMU's path, or a built-in plant's name (its FMI 2.0 FMU, built where needed): what
    ``inspect`` and ``replay --against`` take. A file of that name wins over the built-in."""
    if name in MODELS and not os.path.exists(name):
        return str(build_fmu(name, 2).path)
    return name


def shared_library(folder_name: str, stem: str, source: str, what: str,
                   opt: str = "-O2") -> Path:
    """A small C ``source`` of the package's own (the exit guard, the FMU log callback)
    compiled once per source into the cache as a shared library; InputError naming ``what``
    where it does not compile."""
    folder = cache_root() / folder_name
    path = folder / f"{stem}-{digest((), source)[:16]}.so"
    if path.is_file():
        return path
    with locked(folder / ".lock"):
        if not path.is_file():
            with tempfile.TemporaryDirectory(dir=folder) as tmp:
                src = Path(tmp) / f"{stem}.c"
                src.write_text(source)
                out = Path(tmp) / path.name
                done = subprocess.run([*compiler(), "-shared", "-fPIC", opt, "-o", str(out),
                                       str(src)], capture_output=True, text=True)
                if done.returncode != 0:
                    raise InputError(f"{what} did not compile: {done.stderr.strip()[:200]}")
                os.replace(out, path)
    return path
