"""The SSP package (System Structure and Parameterization 1.0) of the closed loop: the
session's plant FMU and the controller FMU, wired as the session ran them (the plant's
measured output to the controller's y, the controller's u to the plant's input), with the
plant's start values and the seed of the session's comparison run, at the controller's rate
(the Open Simulation Platform's fixed-step annotation, which libcosim reads)."""

from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Any
from xml.etree import ElementTree as ET

from ..errors import InputError

__all__ = ["PlantFile", "plant_file", "write_ssp"]

NS = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
      "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
      "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
      "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations"}


class PlantFile:
    """The plant FMU of a session and its wiring, as the SSP needs them."""

    def __init__(self, path: Path, input: str, output: str, params: dict[str, Any],
                 note: str | None = None):
        self.path, self.input, self.output, self.params, self.note = (path, input, output,
                                                                       params, note)


def plant_file(src: Any, index: int | None) -> PlantFile:
    """The session's plant FMU, its wiring and the start values of its run ``index``
    (with that run's noise seed): a built-in plant is built again from its sources (and
    said so where it differs from the session's file), an FMU file is the one the log
    names."""
    result_plant = src.result.get("plant") or {}
    meta = (src.log.metadata if src.log is not None else {}) or {}
    spec = _session_spec(src, result_plant, meta)
    roles = spec.roles()
    path, note = _fmu_path(spec, result_plant, meta)
    if spec.interface == "me":
        note = ((note + "; ") if note else "") + (
            "the session ran the plant's Model Exchange interface (integrated by the tool); "
            "an SSP engine runs its Co-Simulation interface")
    params: dict[str, Any] = dict(spec.params)
    prof = spec.profile
    if spec.x0 is not None and prof is not None:
        params[prof.rest_parameter] = spec.x0
    seed_param = roles.seed_param
    if seed_param and index is not None and src.log is not None:
        seed = src.log.experiment(index).seed
        if seed is not None:
            params[seed_param] = float(seed)
    return PlantFile(path, roles.input, roles.output, params, note)


def _session_spec(src: Any, result_plant: dict[str, Any], meta: dict[str, Any]) -> Any:
    """The session's PlantSpec: the log's, else the built-in plant the result names."""
    from ..builtin import MODELS
    from ..wiring import PlantSpec

    if isinstance(meta.get("plant"), dict):
        return PlantSpec.from_json(meta["plant"])
    if result_plant.get("name") in MODELS:
        fmi = str(result_plant.get("fmi_version") or "2").split(".")[0]
        return PlantSpec(model=result_plant["name"], fmi=int(fmi))
    raise InputError(f"{src.label}: the SSP needs the plant FMU, which the result does not "
                     "locate: give the session folder or its session.mcap")


def _fmu_path(spec: Any, result_plant: dict[str, Any],
              meta: dict[str, Any]) -> tuple[Path, str | None]:
    """The plant's FMU file and a note where it is not the session's: a built-in plant
    built again (whose file may differ), else the FMU the spec or the log names."""
    if spec.fmu is not None:
        path = Path(spec.fmu)
        recorded = (meta.get("fmu") or {}).get("path")
        if not path.is_file() and recorded:
            path = Path(recorded)
        return path, None
    import hashlib

    from ..build import build_fmu

    path = build_fmu(spec.model, spec.fmi).path
    sha = hashlib.sha256(path.read_bytes()).hexdigest()
    if result_plant.get("sha256") and sha != result_plant["sha256"]:
        return path, (f"the built-in {spec.model} FMU built now (sha256 {sha[:12]}) differs "
                      f"from the session's ({str(result_plant['sha256'])[:12]}): its sources "
                      "or the compiler changed since")
    return path, None


def _q(prefix: str, tag: str) -> str:
    return f"{{{NS[prefix]}}}{tag}"


def _parameters(parent: ET.Element, values: dict[str, Any], name: str) -> None:
    bindings = ET.SubElement(parent, _q("ssd", "ParameterBindings"))
    binding = ET.SubElement(bindings, _q("ssd", "ParameterBinding"))
    pv = ET.SubElement(binding, _q("ssd", "ParameterValues"))
    ps = ET.SubElement(pv, _q("ssv", "ParameterSet"), version="1.0", name=name)
    params = ET.SubElement(ps, _q("ssv", "Parameters"))
    for key, value in values.items():
        p = ET.SubElement(params, _q("ssv", "Parameter"), name=key)
        if isinstance(value, bool):
            ET.SubElement(p, _q("ssv", "Boolean"), value=str(value).lower())
        else:
            ET.SubElement(p, _q("ssv", "Real"), value=repr(float(value)))


def _component(system: ET.Element, name: str, source: str,
               connectors: list[tuple[str, str]], values: dict[str, Any]) -> None:
    comp = ET.SubElement(system, _q("ssd", "Component"), name=name, source=source)
    cons = ET.SubElement(comp, _q("ssd", "Connectors"))
    for cname, kind in connectors:
        c = ET.SubElement(cons, _q("ssd", "Connector"), name=cname, kind=kind)
        ET.SubElement(c, _q("ssc", "Real"))
    if values:
        _parameters(comp, values, f"{name} as the session ran it")


def system_structure(plant: PlantFile, controller_fmu: Path, dt: float,
                     controller_values: dict[str, Any], stop_time: float) -> ET.Element:
    """The SystemStructure.ssd of the loop."""
    for prefix, uri in NS.items():
        ET.register_namespace(prefix, uri)
    root = ET.Element(_q("ssd", "SystemStructureDescription"), version="1.0",
                      name="pilead-fmi closed loop")
    system = ET.SubElement(root, _q("ssd", "System"), name="closed_loop",
                           description="the session's plant and the exported controller")
    elements = ET.SubElement(system, _q("ssd", "Elements"))
    _component(elements, "plant", f"resources/{plant.path.name}",
               [(plant.input, "input"), (plant.output, "output")], plant.params)
    _component(elements, "controller", f"resources/{controller_fmu.name}",
               [("r", "input"), ("y", "input"), ("u", "output")], controller_values)
    connections = ET.SubElement(system, _q("ssd", "Connections"))
    ET.SubElement(connections, _q("ssd", "Connection"), startElement="plant",
                  startConnector=plant.output, endElement="controller", endConnector="y")
    ET.SubElement(connections, _q("ssd", "Connection"), startElement="controller",
                  startConnector="u", endElement="plant", endConnector=plant.input)
    experiment = ET.SubElement(root, _q("ssd", "DefaultExperiment"), startTime="0.0",
                               stopTime=repr(float(stop_time)))
    notes = ET.SubElement(experiment, _q("ssd", "Annotations"))
    note = ET.SubElement(notes, _q("ssc", "Annotation"), type="com.opensimulationplatform")
    algorithm = ET.SubElement(note, _q("osp", "Algorithm"))
    ET.SubElement(algorithm, _q("osp", "FixedStepAlgorithm"), baseStepSize=repr(float(dt)))
    return root


def write_ssp(path: Path, plant: PlantFile, controller_fmu: Path, dt: float,
              controller_values: dict[str, Any], stop_time: float) -> Path:
    """Write the SSP package (a zip: SystemStructure.ssd and resources/ with both FMUs)."""
    if not plant.path.is_file():
        raise InputError(f"the session's plant FMU {plant.path} is not there: the SSP needs it")
    root = system_structure(plant, controller_fmu, dt, controller_values, stop_time)
    tree = ET.ElementTree(root)
    ET.indent(tree)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.part")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        with z.open("SystemStructure.ssd", "w") as f:
            tree.write(f, encoding="UTF-8", xml_declaration=True)
        z.write(plant.path, f"resources/{plant.path.name}")
        z.write(controller_fmu, f"resources/{controller_fmu.name}")
    tmp.replace(path)
    return path
