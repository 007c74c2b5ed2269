"""layerlux.profiles: the physics core.

Layers and stacks, Fresnel terms, the exact model of a half-space (the
tabulated Monte Carlo of :mod:`layerlux.profiles.exact`, with single
scattering and the radiance a camera sees), the dipole (Jensen et al. 2001) and the
multipole (Donner & Jensen 2005), Hankel transforms on log grids (QFHT and
FFTLog), Hankel-domain adding of N layers, the stack-level profiles, the Monte Carlo
reference (montecarlo) and the renderer's profile bases (wavelet).

Units: mm, mm^-1; R(r), T(r) in mm^-2; outputs (3, n), channel first.

    >>> from layerlux.profiles import LayerStack, reflectance
    >>> stack = LayerStack.preset("marble")
    >>> R = reflectance(stack, [0.0, 1.0, 2.0])   # (3, 3), mm^-2
    >>> Q = radiance(stack, [0.5, 1.0], view_deg=10.0)   # pi L / P towards a camera, (3, 2)
"""

from .layer import MATERIAL_FORMAT, Layer, LayerStack, preset_layer, preset_names
from .model import (
    MODELS,
    effective_layers,
    models_used,
    radiance,
    radiance_peak,
    energy_radius,
    grid_profiles,
    profile_grid,
    reflectance,
    total_reflectance,
    total_transmittance,
    transmittance,
)
from .wavelet import (
    TABLE2_COUNTS,
    BoxBasis,
    HaarBasis,
    ProfileBasis,
    choose_r_max,
    edge_response,
    make_basis,
)

__all__ = [
    "Layer",
    "LayerStack",
    "MATERIAL_FORMAT",
    "preset_layer",
    "preset_names",
    "reflectance",
    "transmittance",
    "radiance",
    "radiance_peak",
    "models_used",
    "MODELS",
    "total_reflectance",
    "total_transmittance",
    "grid_profiles",
    "profile_grid",
    "energy_radius",
    "effective_layers",
    "ProfileBasis",
    "HaarBasis",
    "BoxBasis",
    "make_basis",
    "choose_r_max",
    "edge_response",
    "TABLE2_COUNTS",
]
