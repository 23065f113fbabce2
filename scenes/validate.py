"""Checks of written scene files: USD through usd-core's UsdValidation, OpenSCENARIO and OpenDRIVE
through the ASAM Quality Checker bundles (schema and rules), glTF binaries by parsing their structure,
KITTI tracking text by parsing every line."""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path

from core.errors import InputError


def usd_validation_errors(stage_or_path) -> list[str]:
    """Messages of every UsdValidation error (not warnings) on a stage, with all validators loaded.

    usd-core 26.11 has no usdchecker/ComplianceChecker; this is its replacement.
    """
    from pxr import Usd, UsdValidation

    stage = stage_or_path if isinstance(stage_or_path, Usd.Stage) else Usd.Stage.Open(str(stage_or_path))
    ctx = UsdValidation.ValidationContext(UsdValidation.ValidationRegistry().GetOrLoadAllValidators())
    return [f"{e.GetName()}: {e.GetMessage()}" for e in ctx.Validate(stage)
            if e.GetType() == UsdValidation.ValidationErrorType.Error]


def usd_nonfinite_errors(stage_or_path) -> list[str]:
    """Attributes holding NaN or infinity, at their default and every time sample (UsdValidation
    accepts ``focalLength = inf``, which no renderer can use)."""
    import numpy as np
    from pxr import Usd

    stage = stage_or_path if isinstance(stage_or_path, Usd.Stage) else Usd.Stage.Open(str(stage_or_path))
    errors = []
    for prim in stage.Traverse():
        for attr in prim.GetAttributes():
            times = [Usd.TimeCode.Default(), *(Usd.TimeCode(t) for t in attr.GetTimeSamples())]
            for t in times:
                v = attr.Get(t)
                if v is None or isinstance(v, (str, bool)):
                    continue
                try:
                    arr = np.asarray(v, dtype=np.float64)
                except (TypeError, ValueError):
                    continue  # tokens, asset paths, relationships: not numbers
                if not np.all(np.isfinite(arr)):
                    when = "default" if t.IsDefault() else f"time {t.GetValue():g}"
                    errors.append(f"NonFiniteValue: {attr.GetPath()} holds nan or inf ({when})")
                    break
    return errors


def glb_errors(path: str | os.PathLike) -> list[str]:
    """Structural problems of a .glb: header, chunks, and every accessor inside its buffer view."""
    from assets_out.gltf_builder import read_glb

    try:
        doc, binary = read_glb(Path(path).read_bytes())
    except ValueError as e:
        return [str(e)]
    errors = []
    if doc.get("asset", {}).get("version") != "2.0":
        errors.append("asset.version is not 2.0")
    views = doc.get("bufferViews", [])
    for i, v in enumerate(views):
        if v.get("byteOffset", 0) + v["byteLength"] > len(binary):
            errors.append(f"bufferView {i} runs past the BIN chunk")
    sizes = {5126: 4, 5125: 4, 5123: 2, 5121: 1, 5122: 2, 5120: 1}
    widths = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}
    for i, a in enumerate(doc.get("accessors", [])):
        need = a["count"] * widths[a["type"]] * sizes[a["componentType"]] + a.get("byteOffset", 0)
        if need > views[a["bufferView"]]["byteLength"]:
            errors.append(f"accessor {i} is larger than its bufferView")
    errors += glb_nonfinite_errors(doc, binary)
    for m, mesh in enumerate(doc.get("meshes", [])):
        for p, prim in enumerate(mesh["primitives"]):
            if "POSITION" not in prim["attributes"]:
                errors.append(f"mesh {m} primitive {p} has no POSITION")
    return errors


def glb_nonfinite_errors(doc: dict, binary: bytes) -> list[str]:
    """NaN or infinity in a glb's JSON (node transforms, accessor bounds) or in its float accessors (vertex
    data, animation samples): no viewer can place such a node."""
    import math

    import numpy as np

    from assets_out.gltf_builder import read_accessor

    errors = []
    stack = [("", doc)]
    while stack:
        where, v = stack.pop()
        if isinstance(v, float) and not math.isfinite(v):
            errors.append(f"NonFiniteValue: JSON {where} holds {v}")
        elif isinstance(v, dict):
            stack.extend((f"{where}.{k}", x) for k, x in v.items())
        elif isinstance(v, list):
            stack.extend((f"{where}[{i}]", x) for i, x in enumerate(v))
    for i, a in enumerate(doc.get("accessors", [])):
        if a.get("componentType") != 5126:
            continue
        try:
            data = read_accessor(doc, binary, i)
        except (KeyError, ValueError, IndexError):
            continue  # a structural error, reported by glb_errors
        if not np.all(np.isfinite(data)):
            errors.append(f"NonFiniteValue: accessor {i} holds nan or inf")
    return errors[:20]


def validate_file(path: str | os.PathLike) -> list[str]:
    """Errors of a scene or asset file, by suffix (.usd/.usda/.usdc, .glb, .xosc, .xodr, .txt)."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such file")
    suffix = p.suffix.lower()
    if suffix in (".usd", ".usda", ".usdc"):
        from scenes.usd_scene import open_stage

        try:
            stage = open_stage(p)
        except InputError as e:
            return [str(e)]
        return usd_validation_errors(stage) + usd_nonfinite_errors(stage)
    if suffix == ".glb":
        return glb_errors(p)
    if suffix in QC_BUNDLES:
        try:
            return list(asam_quality_check(p).errors)
        except ImportError as e:
            raise InputError(f"cannot validate {p}: {e}") from None
    if suffix == ".txt":  # KITTI tracking text: every line must parse
        from perceive.formats.kitti_tracking import read_kitti_tracking

        try:
            read_kitti_tracking(p)
        except InputError as e:
            return [str(e)]
        return []
    raise InputError(f"{p}: cannot validate {suffix!r} files (use .usd, .usda, .usdc, .glb, .xosc, .xodr or .txt)")


@dataclass(frozen=True)
class QualityReport:
    """What an ASAM Quality Checker bundle found in one file."""

    bundle: str
    """Checker bundle name (``xodrBundle``, ``xoscBundle``)."""
    issues: tuple[str, ...]
    """``<checker id>: <level>: <description>`` of every issue, errors and warnings alike."""
    errors: tuple[str, ...]
    """The issues of level ERROR, and checkers that failed to run."""
    skipped: dict[str, str]
    """Checker id -> the bundle's reason, for every checker that did not run."""
    completed: tuple[str, ...]
    """Ids of the checkers that ran to completion."""


QC_BUNDLES = {".xodr": "qc_opendrive", ".xosc": "qc_openscenario"}
"""Suffix -> the ASAM Quality Checker package that checks it (PyPI asam-qc-opendrive,
asam-qc-openscenarioxml; dev dependencies, the first installed with --no-deps by make setup)."""


def asam_quality_check(path: str | os.PathLike) -> QualityReport:
    """Run the ASAM Quality Checker bundle of an .xodr or .xosc file in-process (every checker the
    bundle has, with its default parameters). Raises ImportError where the bundle is not installed."""
    import importlib

    p = Path(path).resolve()
    package = QC_BUNDLES.get(p.suffix.lower())
    if package is None:
        raise InputError(f"{p}: no ASAM checker bundle for {p.suffix!r} files (use .xodr or .xosc)")
    root_logger = logging.getLogger()
    handlers, level = list(root_logger.handlers), root_logger.level
    try:
        main = importlib.import_module(f"{package}.main")
        constants = importlib.import_module(f"{package}.constants")
        from qc_baselib import Configuration, IssueSeverity, Result, StatusType
    except ImportError as e:
        raise ImportError(f"the ASAM checker {package} is not installed (make test installs it): {e}") from None
    finally:  # the bundles configure the root logger on import; ours stays as it was
        root_logger.handlers[:], root_logger.level = handlers, level
    config = Configuration()
    config.set_config_param("InputFile", str(p))
    result = Result()
    result.register_checker_bundle(name=constants.BUNDLE_NAME, description="", version=constants.BUNDLE_VERSION,
                                   summary="")
    cwd, disabled = os.getcwd(), logging.root.manager.disable
    logging.disable(logging.INFO)  # the bundles log every check they run at INFO on the root logger
    try:  # the OpenSCENARIO bundle changes directory to resolve the road network file
        main.run_checks(config, result)
    finally:
        os.chdir(cwd)
        logging.disable(disabled)
    issues, errors, skipped, completed = [], [], {}, []
    for checker in result.get_checker_results(constants.BUNDLE_NAME):
        for issue in checker.issues:
            line = f"{checker.checker_id}: {IssueSeverity(issue.level).name}: {issue.description}"
            issues.append(line)
            if issue.level == IssueSeverity.ERROR:
                errors.append(line)
        if checker.status == StatusType.SKIPPED:
            skipped[checker.checker_id] = checker.summary
        elif checker.status == StatusType.ERROR:
            errors.append(f"{checker.checker_id}: did not run: {checker.summary}")
        else:
            completed.append(checker.checker_id)
    return QualityReport(bundle=constants.BUNDLE_NAME, issues=tuple(issues), errors=tuple(errors), skipped=skipped,
                         completed=tuple(completed))
