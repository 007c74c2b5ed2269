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


# The names below are loaded on first use (PEP 562), so that importing one light
# module of the package (``layerlux.profiles.presets`` for the command line's
# --help) does not import numpy, scipy and numba.
from ._lazy import attach

_WHERE = {
    "Layer": "layer",
    "LayerStack": "layer",
    "MATERIAL_FORMAT": "layer",
    "preset_layer": "layer",
    "preset_names": "presets",
    "reflectance": "model",
    "transmittance": "model",
    "radiance": "model",
    "radiance_peak": "model",
    "models_used": "model",
    "MODELS": "choices",
    "total_reflectance": "model",
    "total_transmittance": "model",
    "grid_profiles": "model",
    "profile_grid": "model",
    "energy_radius": "model",
    "effective_layers": "model",
    "ProfileBasis": "wavelet",
    "HaarBasis": "wavelet",
    "BoxBasis": "wavelet",
    "make_basis": "wavelet",
    "choose_r_max": "wavelet",
    "edge_response": "wavelet",
    "TABLE2_COUNTS": "wavelet",
}

__all__ = list(_WHERE)
__getattr__, __dir__ = attach(__name__, _WHERE, globals())
