"""Slow baselines the fast paths are measured against (benchmark use only).

:func:`fft2d_reflectance` is the way layered profiles were computed before
transforms on log grids: Donner & Jensen (2005), sec. 4 ("Adding profiles"),
sample every layer's R(r) and T(r) on a square pixel grid, take 2-D FFTs,
combine them frequency by frequency with the Kubelka-Munk adding equations,
and transform back once.  For a finite layer over a semi-infinite one

    R = R_1+ + T_1+ R_2 T_1- / (1 - R_1- R_2)            (their eq. 16-17)

with R_1+, T_1+ for light arriving from above, R_1-, T_1- from below, and R_2
the half-space's reflectance.  Its cost is five N x N FFTs plus N^2 / 4 profile
evaluations; its error comes from the pixel pitch (the profiles are sharply
peaked at r = 0) and from the periodic wrap of the square.

Units: mm, mm^-2; outputs (3, n), channel first.

Reference: C. Donner, H. W. Jensen, "Light diffusion in multi-layered
translucent materials", ACM TOG 24(3), 1032-1039 (2005).
"""

from __future__ import annotations

import numpy as np
import scipy.fft

from layerlux.profiles import LayerStack, dipole, multipole
from layerlux.profiles.fresnel import interface_etas

__all__ = ["fft2d_reflectance"]


def fft2d_reflectance(stack: LayerStack, r_mm, n: int, half_width_mm: float) -> np.ndarray:
    """R(r_mm) of a two-layer stack (finite over semi-infinite) by 2-D FFTs.

    Parameters
    ----------
    stack : LayerStack
        Exactly two layers, the second semi-infinite.
    r_mm : (m,) float, mm
    n : int
        Pixels along each side of the square (even).
    half_width_mm : float
        Half the side of the square, mm; the pitch is 2 half_width / n.

    Returns
    -------
    (3, m) float, mm^-2 (zero beyond the half width).
    """
    if len(stack.layers) != 2 or not stack.layers[1].semi_infinite or stack.layers[0].semi_infinite:
        raise ValueError("fft2d_reflectance needs a finite layer over a semi-infinite one")
    if n < 8 or n % 2:
        raise ValueError(f"n must be an even number of pixels >= 8, got {n}")
    top, bottom = stack.layers
    (eta_a, eta_b), (eta_c, _) = interface_etas(stack)
    pitch = 2.0 * half_width_mm / n
    # the profiles are radial: evaluate them on one quadrant of pixel centres
    # (offsets 0 .. n/2 pixels along x and y) and mirror into the full square
    q = np.arange(n // 2 + 1) * pitch
    rq = np.hypot(q[:, None], q[None, :]).ravel()
    R_dn, T_dn, _ = multipole.profiles(rq, top, eta_top=eta_a, eta_bottom=eta_b)
    R_up, T_up, _ = multipole.profiles(rq, top, eta_top=eta_b, eta_bottom=eta_a)
    R_half = dipole.reflectance(rq, bottom, eta=eta_c)
    fold = np.abs(np.arange(n) - n // 2)
    m = q.size

    def spectrum(profile):
        square = profile.reshape(3, m, m)[:, fold[:, None], fold[None, :]]
        # pitch^2 times the DFT approximates the continuous 2-D Fourier transform
        return pitch * pitch * scipy.fft.rfft2(np.fft.ifftshift(square, axes=(1, 2)), workers=1)

    Rd, Td, Ru, Tu, Rh = (spectrum(p) for p in (R_dn, T_dn, R_up, T_up, R_half))
    total = Rd + Td * Rh * Tu / (1.0 - Ru * Rh)
    image = np.fft.fftshift(scipy.fft.irfft2(total, s=(n, n), workers=1), axes=(1, 2)) / (pitch * pitch)
    ray = image[:, n // 2, n // 2 :]  # from the centre pixel along +x
    r = np.asarray(r_mm, dtype=float)
    return np.stack([np.interp(r, q[: ray.shape[1]], ray[c], right=0.0) for c in range(3)])
