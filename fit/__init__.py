"""layerlux.fit: nlopt fits of absorption, scattering, index and thickness to a radial profile.

Units: mm, mm^-1; profiles Q(r) = pi L / P in mm^-2 per unit incident power
(see :class:`layerlux.acquire.RadialProfile`); per-channel arrays channel first.

    >>> from layerlux.acquire import RadialProfile
    >>> from layerlux.fit import fit_profile
    >>> res = fit_profile(RadialProfile.from_json("profile.json"))   # semi-infinite, sigma_a and sigma_s' per channel
    >>> print(res.summary()); res.to_json("material.json"); res.plot("fit.png")

Modules: :mod:`~layerlux.fit.forward` (what the camera measures: the radiance
model and the beam), :mod:`~layerlux.fit.params` (free parameters, bounds,
coordinates), :mod:`~layerlux.fit.objective` (weighted least squares on
log Q), :mod:`~layerlux.fit.optimize` (nlopt global and local stages),
:mod:`~layerlux.fit.result` (:class:`FitResult`), :mod:`~layerlux.fit.driver`
(:func:`fit_profile`).
"""

from layerlux.profiles._lazy import attach

_WHERE = {
    "fit_profile": "driver",
    "default_template": "driver",
    "is_absolute": "driver",
    "FitResult": "result",
    "FitWarning": "result",
    "FIT_FORMAT": "result",
    "ForwardModel": "forward",
    "radiance": "forward",
    "radiance_weights": "forward",
    "surface_hat": "forward",
    "RADIANCE_MODELS": "forward",
    "Objective": "objective",
    "select_bins": "objective",
    "minimise": "optimize",
    "GLOBAL_ALGORITHMS": "optimize",
    "LOCAL_ALGORITHMS": "optimize",
    "FreeParameter": "params",
    "Parameterisation": "params",
    "parse_free": "params",
    "DEFAULT_BOUNDS": "params",
}

__all__ = list(_WHERE)
__getattr__, __dir__ = attach(__name__, _WHERE, globals())
