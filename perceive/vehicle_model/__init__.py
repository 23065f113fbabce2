"""The part-level deformable vehicle model (paper §4): procedural template with 18 parts, UV atlas,
mirror map and keypoints; procedural vehicle library over seven types; PCA shape basis
(docs/design.md#vehicle-model).

Public API::

    from perceive.vehicle_model import load_default_model
    model = load_default_model()                  # cached; shipped basis + template from code
    v = model.vertices(model.sample_coeffs("suv", rng))
    mesh = model.mesh(coeffs)                      # VehicleMesh with parts and UVs
"""

from perceive.vehicle_model.basis import (
    BasisFileError,
    ShapeBasis,
    build_basis,
    load_basis,
    reconstruction_errors,
    save_basis,
)
from perceive.vehicle_model.model import (
    DEFAULT_BASIS_PATH,
    Template,
    VehicleModel,
    build_library_basis,
    build_template,
    load_default_model,
    load_model,
)
from perceive.vehicle_model.template import DEFAULT, FINE, PRESETS, TemplateConfig, VehicleParams

__all__ = [
    "DEFAULT",
    "DEFAULT_BASIS_PATH",
    "FINE",
    "PRESETS",
    "BasisFileError",
    "ShapeBasis",
    "Template",
    "TemplateConfig",
    "VehicleModel",
    "VehicleParams",
    "build_basis",
    "build_library_basis",
    "build_template",
    "load_basis",
    "load_default_model",
    "load_model",
    "reconstruction_errors",
    "save_basis",
]
