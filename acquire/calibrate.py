"""Scale and radiometric calibration: the ChArUco board and the white reference.

Units: plane coordinates in mm, pixel coordinates in pixels (centre of pixel
(x, y) at integer x, y), pitch in mm per pixel, areas in mm^2, the profile in
mm^-2.

Scale.  The board lies in the sample plane and is photographed from the
camera's measuring pose.  Its ChArUco corners (OpenCV's ``CharucoDetector``)
are matched to their known positions on the board and a homography H maps
pixels to plane millimetres (least squares over all corners,
``cv2.findHomography``).  The pitch at a pixel is sqrt(|det J|) with J the
Jacobian of that map (mm per pixel along a geometric-mean axis); the area a
pixel covers on the plane is |det J|.  Lens distortion is not modelled: a
board residual (``rms_px``) above 0.5 px raises a warning.  Without a board
the capture gives ``pixel_pitch_mm`` and the map is a pure scale
(:func:`pitch_map`, X = p x, Y = p y): the camera is taken to look square on
to the sample, and mild perspective is then not corrected (a tilt theta
stretches one axis by 1 / cos theta, 0.4 % at 5 degrees).

Radiometry (the calibration equation).  Let S(x) be the sample's exposure
rate at pixel x and S_w(x) the white reference's, both dark-subtracted and
flat-fielded, in the same camera units, and let k be the camera's factor from
radiance to exposure rate.  A Lambertian standard of reflectance rho lit by a
beam of power P_w sends out radiance L_w(x) = rho E_w(x) / pi, with E_w the
beam's irradiance, and the integral of E_w over the plane is P_w.  Summing the
white image over the beam with each pixel's plane area A_j,

    sum_j S_w(j) A_j = k rho P_w / pi.

The sample, lit by power P = P_w / power_ratio, gives S(x) = k L(x), hence

    Q(x) = pi L(x) / P = rho * power_ratio * S(x) / sum_j S_w(j) A_j    [mm^-2].

Q is the measured radiance towards the camera expressed as an equivalent
Lambertian exitance per unit incident power: it equals the diffuse
reflectance profile R_d(x) only where the sample's exitance is Lambertian (Kienle &
Patterson, JOSA A 14(1), 246, 1997; d'Eon, "A better dipole", 2012).  The
beam's power incident on the sample, specular reflection included, is what
Q is per: Q is not divided by the Fresnel transmittance of the surface.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from .capture import Board

__all__ = ["PlaneMap", "AcquireWarning", "detect_board", "plane_map", "pitch_map", "board_image"]

#: fewest ChArUco corners that give a trustworthy homography (8 parameters, and margin)
MIN_CORNERS = 8
#: board reprojection residual above which a warning is raised, px
MAX_RMS_PX = 0.5


class AcquireWarning(UserWarning):
    """Input that is usable but suspect (an anisotropic spot, a profile cut off by the frame, ...)."""


def _board(board: Board):
    import cv2

    dic = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, board.dictionary))
    return cv2.aruco.CharucoBoard((board.squares_x, board.squares_y), board.square_mm, board.marker_mm, dic)


def board_image(board: Board, size_px: tuple[int, int], *, margin_px: int = 0) -> tuple[np.ndarray, float, tuple[float, float]]:
    """Render a board flat, as OpenCV draws it: (image (h, w) uint8, px per mm, (x0, y0) offset in px).

    A board point (X, Y) mm lands at continuous image position
    (x0 + X * px_per_mm, y0 + Y * px_per_mm), pixel centres at half-integers
    of that continuous frame.
    """
    b = _board(board)
    w, h = size_px
    img = b.generateImage((w, h), marginSize=margin_px, borderBits=1)
    bw, bh = board.squares_x * board.square_mm, board.squares_y * board.square_mm
    scale = min((w - 2 * margin_px) / bw, (h - 2 * margin_px) / bh)
    # OpenCV centres the board in the image after the margin
    x0 = (w - bw * scale) / 2.0
    y0 = (h - bh * scale) / 2.0
    return img, scale, (x0, y0)


def detect_board(gray: np.ndarray, board: Board) -> tuple[np.ndarray, np.ndarray]:
    """ChArUco corners in a grayscale image: (pixels (n, 2), board mm (n, 2)).

    Raises ValueError when fewer than 8 corners are found (no board, the wrong
    dictionary or square count, or a blurred or over-exposed shot).
    """
    import cv2

    b = _board(board)
    det = cv2.aruco.CharucoDetector(b)
    corners, ids, _, marker_ids = det.detectBoard(gray)
    n = 0 if ids is None else len(ids)
    if n < MIN_CORNERS:
        n_markers = 0 if marker_ids is None else len(marker_ids)
        raise ValueError(
            f"no usable ChArUco board in {board.path.name}: found {n} corners and {n_markers} markers, "
            f"need >= {MIN_CORNERS} corners (check board.squares_x/squares_y and board.dictionary "
            f"{board.dictionary}, focus and exposure)"
        )
    obj = b.getChessboardCorners()[ids.ravel(), :2]
    return corners.reshape(-1, 2).astype(np.float64), np.asarray(obj, np.float64)


@dataclass(frozen=True)
class PlaneMap:
    """The homography from image pixels to sample-plane millimetres.

    Attributes
    ----------
    H : (3, 3) float
        Plane mm (homogeneous) = H @ (x, y, 1).
    rms_px : float
        Root-mean-square residual of the board corners, mapped back to pixels.
    n_corners : int
    pitch_rel_stderr : float
        Rough relative standard error of the pitch (rms / (sqrt(n) * corner spread)).
    """

    H: np.ndarray
    rms_px: float
    n_corners: int
    pitch_rel_stderr: float = 0.0

    def __post_init__(self) -> None:
        H = np.array(self.H, dtype=np.float64)
        H.setflags(write=False)
        object.__setattr__(self, "H", H)

    @property
    def H_inv(self) -> np.ndarray:
        return np.linalg.inv(self.H)

    def to_plane(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Pixel (x, y) -> plane (X, Y) mm, broadcasting."""
        h = self.H
        x = np.asarray(x, np.float64)
        y = np.asarray(y, np.float64)
        w = h[2, 0] * x + h[2, 1] * y + h[2, 2]
        return (h[0, 0] * x + h[0, 1] * y + h[0, 2]) / w, (h[1, 0] * x + h[1, 1] * y + h[1, 2]) / w

    def to_pixels(self, X, Y) -> tuple[np.ndarray, np.ndarray]:
        """Plane (X, Y) mm -> pixel (x, y), broadcasting."""
        h = self.H_inv
        X = np.asarray(X, np.float64)
        Y = np.asarray(Y, np.float64)
        w = h[2, 0] * X + h[2, 1] * Y + h[2, 2]
        return (h[0, 0] * X + h[0, 1] * Y + h[0, 2]) / w, (h[1, 0] * X + h[1, 1] * Y + h[1, 2]) / w

    def area_mm2(self, x, y) -> np.ndarray:
        """|det J| at pixel (x, y): the plane area one pixel covers, mm^2.

        For X = (a.p)/(c.p), Y = (b.p)/(c.p) with p = (x, y, 1), det J = det(H) / (c.p)^3.
        """
        h = self.H
        w = h[2, 0] * np.asarray(x, np.float64) + h[2, 1] * np.asarray(y, np.float64) + h[2, 2]
        return np.abs(np.linalg.det(h) / w**3)

    def pitch_mm(self, x, y) -> float | np.ndarray:
        """sqrt(|det J|): the pixel pitch on the plane at pixel (x, y), mm."""
        return np.sqrt(self.area_mm2(x, y))

    @property
    def is_pure_scale(self) -> bool:
        """True when the map is X = p x + a, Y = p y + b (circles on the plane are circles in pixels)."""
        h = self.H / self.H[2, 2]
        p = h[0, 0]
        return bool(abs(h[2, 0]) + abs(h[2, 1]) + abs(h[0, 1]) + abs(h[1, 0]) <= 1e-12 * abs(p) and math.isclose(h[1, 1], p, rel_tol=1e-12))

    def to_dict(self) -> dict:
        return {"H": self.H.tolist(), "rms_px": self.rms_px, "n_corners": self.n_corners, "pitch_rel_stderr": self.pitch_rel_stderr}

    @classmethod
    def from_dict(cls, d: dict) -> "PlaneMap":
        return cls(np.asarray(d["H"], float), float(d.get("rms_px", 0.0)), int(d.get("n_corners", 0)), float(d.get("pitch_rel_stderr", 0.0)))


def pitch_map(pixel_pitch_mm: float) -> PlaneMap:
    """The pure-scale map X = p x, Y = p y of a given pitch p (mm per pixel): no board, no perspective.

    It has no board corners (``n_corners`` 0, ``rms_px`` 0) and no pitch
    error of its own (``pitch_rel_stderr`` 0: the given pitch is taken as exact).
    """
    p = float(pixel_pitch_mm)
    if not (math.isfinite(p) and p > 0):
        raise ValueError(f"pixel_pitch_mm must be > 0 mm, got {pixel_pitch_mm!r}")
    return PlaneMap(np.diag([p, p, 1.0]), 0.0, 0, 0.0)


def plane_map(gray: np.ndarray, board: Board) -> PlaneMap:
    """Detect the board and fit the pixel -> plane homography (warns if the residual is large)."""
    import cv2

    px, mm = detect_board(gray, board)
    H, _ = cv2.findHomography(px, mm, 0)
    if H is None or not np.all(np.isfinite(H)):
        raise ValueError(f"the ChArUco corners in {board.path.name} do not determine a homography (degenerate layout)")
    pm = PlaneMap(H / H[2, 2], 0.0, len(px))
    bx, by = pm.to_pixels(mm[:, 0], mm[:, 1])
    rms = float(np.sqrt(np.mean((bx - px[:, 0]) ** 2 + (by - px[:, 1]) ** 2)))
    pm = PlaneMap(pm.H, rms, len(px), pitch_rel_stderr(px, rms))
    if rms > MAX_RMS_PX:
        warnings.warn(
            f"ChArUco board residual is {rms:.2f} px RMS over {len(px)} corners (> {MAX_RMS_PX} px): "
            "lens distortion or a board that is not flat; the scale may be off",
            AcquireWarning,
            stacklevel=2,
        )
    return pm


def _pixel_grid(shape: tuple[int, int]):
    h, w = shape
    return np.arange(w, dtype=np.float64)[None, :], np.arange(h, dtype=np.float64)[:, None]


def white_scale(
    white_rate: np.ndarray,
    valid: np.ndarray,
    plane: PlaneMap,
    centre_px: tuple[float, float],
    reflectance: np.ndarray,
    power_ratio: float,
    *,
    radius_mm: float,
    flat_bad: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The calibration factor rho * power_ratio / sum_j S_w(j) A_j per channel (see module notes).

    The sum runs over the disc of ``radius_mm`` round the beam centre (which
    must lie inside the frame, and hold no clipped pixel; ``flat_bad`` marks
    the pixels that the flat field, not the white, made invalid, so that the
    error names the right image).  Returns
    (scale (3,) in mm^-2 per (DN/s), white power sum (3,) in DN/s mm^2).
    """
    xg, yg = _pixel_grid(valid.shape)
    X, Y = plane.to_plane(xg, yg)
    Xc, Yc = plane.to_plane(centre_px[0], centre_px[1])
    inside = (X - Xc) ** 2 + (Y - Yc) ** 2 <= radius_mm**2
    bad = int(np.count_nonzero(inside & ~valid))
    from_flat = int(np.count_nonzero(inside & flat_bad)) if flat_bad is not None else 0
    if from_flat:
        raise ValueError(
            f"the flat field is invalid (non-finite, clipped, or below 5% of its median) in {from_flat} "
            f"pixels within {radius_mm:.3g} mm of the white reference's beam: retake or repair the flat field"
        )
    if bad:
        raise ValueError(
            f"the white reference is clipped (or otherwise invalid) in {bad} pixels within {radius_mm:.3g} mm "
            "of the beam: take it with a shorter exposure (or add a bracket), and check its dark frame"
        )
    A = plane.area_mm2(xg, yg)
    rho2 = (X - Xc) ** 2 + (Y - Yc) ** 2
    total = np.array([float(np.sum(white_rate[..., c] * A, where=inside)) for c in range(3)])
    if not np.all(total > 0):
        raise ValueError(f"the white reference holds no light round the beam (sum {total.tolist()} DN/s mm^2)")
    m2 = np.array([float(np.sum(white_rate[..., c] * A * rho2, where=inside)) for c in range(3)])
    # 1/e^2 radius of the Gaussian with the same second moment, w = sqrt(2 <rho^2>)
    radius = np.sqrt(2.0 * np.maximum(m2, 0.0) / total)
    return np.asarray(reflectance, float) * float(power_ratio) / total, total, radius


def pitch_rel_stderr(px: np.ndarray, rms_px: float) -> float:
    """Rough relative standard error of the pitch from the board fit: rms / (sqrt(n) * corner spread)."""
    spread = float(np.sqrt(np.mean(np.sum((px - px.mean(axis=0)) ** 2, axis=1))))
    return rms_px / (math.sqrt(len(px)) * spread) if spread > 0 else float("inf")
