"""layerlux.acquire: HDR photos of a beam-lit sample -> calibrated radial profile.

Units: mm on the sample plane; the profile Q(r) = pi L(r) / P_incident in
mm^-2 (the radiance towards the camera as an equivalent Lambertian exitance,
per unit incident beam power; see :mod:`layerlux.acquire.calibrate` for the
calibration equation).  A capture without a white reference gives a
relative profile (``absolute`` False: Q up to one unknown factor, see
:data:`RELATIVE_NORMALISATION`).  Images are (H, W, 3), channel last; profiles (3, n),
channel first.

    >>> from layerlux.acquire import Capture, measure
    >>> profile = measure(Capture.from_json("sample_data/plastic/capture.json"))
    >>> profile.to_json("profile.json")

One module per step: :mod:`.capture` (the ``layerlux.capture/1`` file),
:mod:`.hdr` (reading, linearising, bracket merging), :mod:`.calibrate`
(ChArUco scale and homography, white-reference radiometry), :mod:`.centre`
(incidence point), :mod:`.radial` (binning, checks, :class:`RadialProfile`),
:mod:`.pipeline` (:func:`measure`), :mod:`.synthetic` (captures of a known
material), :mod:`.plot` (a diagnostic figure).
"""

from layerlux.profiles._lazy import attach

_WHERE = {
    "AcquireWarning": "calibrate",
    "CAPTURE_FORMAT": "capture",
    "Capture": "capture",
    "Centre": "centre",
    "Measurement": "pipeline",
    "PROFILE_FORMAT": "radial",
    "PlaneMap": "calibrate",
    "QUANTITY": "radial",
    "RELATIVE_NORMALISATION": "radial",
    "RadialProfile": "radial",
    "bin_edges": "radial",
    "bin_image": "radial",
    "find_centre": "centre",
    "measure": "pipeline",
    "measure_with_image": "pipeline",
}

__all__ = list(_WHERE)
__getattr__, __dir__ = attach(__name__, _WHERE, globals())
