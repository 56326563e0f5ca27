"""Stereo calibration files and rectification.

Calibration
-----------
A calibrated stereo pair is described by the two pinhole cameras
``K_l, D_l`` and ``K_r, D_r`` (3x3 intrinsic matrices in pixels and OpenCV
distortion coefficients ``k1 k2 p1 p2 [k3 ...]``) and by the pose of the right
camera in the left camera's frame, ``X_r = R X_l + T`` (OpenCV's
``stereoCalibrate`` convention; for a right camera beside the left one
``T ~ (-B, 0, 0)`` with baseline ``B``). :func:`load_calibration` reads two
file layouts:

* OpenCV FileStorage YAML/XML (``.yaml``, ``.yml``, ``.xml``) with the keys
  ``M1 D1 M2 D2 R T``, as written by OpenCV's stereo calibration samples and
  shipped with SurgT (``samples/surgt/calibration.yaml``). ``T`` is in the
  unit of the calibration target, millimetres for SurgT.
* STIR's ``calib.json`` (``.json``) with the keys ``leftcameramat``,
  ``rightcameramat`` (3x3 nested lists), ``leftdistortioncoeffs``,
  ``rightdistortioncoeffs`` (flat or nested lists), ``rotation`` (3x3 nested
  list, or a Rodrigues 3-vector) and ``translation`` (3-vector). STIR's own
  loader (STIRLoader, ``baseline_mm = translation[0] * 1000``) reads the
  translation in **metres**, so that is the default unit for ``.json``.

Either default can be overridden with ``translation_unit``. Whatever the unit,
the loaded baseline must lie in ``[min_baseline_mm, max_baseline_mm]`` (a
wrong unit is off by a factor of 1000 and is caught there, never guessed).

Rectification
-------------
``cv.stereoRectify`` (Bouguet's method) rotates both cameras by ``R1, R2``
so that their image planes are coplanar and their rows are aligned, and gives
the new projections ``P1 = [f 0 cx1 0; 0 f cy 0; 0 0 1 0]`` and
``P2 = [f 0 cx2 -f B; 0 f cy 0; 0 0 1 0]``. A scene point at depth ``Z`` then
appears in the rectified left and right images at ``x_l = f X / Z + cx1`` and
``x_r = f (X - B) / Z + cx2`` on the same row, so with the disparity
``d = x_l - x_r``

    Z = f B / (d + doffs),    doffs = cx2 - cx1,

which is the Middlebury convention (``doffs`` = x-difference of the principal
points). With ``CALIB_ZERO_DISPARITY`` (the default here) ``cx1 = cx2`` and
``doffs = 0``. The undistort-and-rectify lookup maps are built once
(``cv.initUndistortRectifyMap``) and each frame pair costs two ``cv.remap``.

References
----------
J.-Y. Bouguet, Camera Calibration Toolbox for Matlab (rectification).
G. Bradski, A. Kaehler, *Learning OpenCV*, ch. 12 (stereo imaging).
"""
from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import cv2 as cv
import numpy as np

from .._validate import as_points_xy, check_frame
from ..errors import InputError

__all__ = ["StereoCalibration", "StereoRectifier", "load_calibration", "check_calibration_fits", "TRANSLATION_UNITS_TO_MM",
           "MIN_BASELINE_MM", "MAX_BASELINE_MM", "PRINCIPAL_POINT_MAX_OFFSET_FRAC"]

#: Factors converting a translation unit to millimetres.
TRANSLATION_UNITS_TO_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0}

#: Plausible baseline range for a stereo endoscope up to a desktop stereo rig
#: (Middlebury: 193 mm); a baseline outside means a wrong translation unit.
MIN_BASELINE_MM = 0.5
MAX_BASELINE_MM = 1000.0

_OPENCV_KEYS = ("M1", "D1", "M2", "D2", "R", "T")
_STIR_KEYS = ("leftcameramat", "rightcameramat", "leftdistortioncoeffs", "rightdistortioncoeffs",
              "translation", "rotation")
_DIST_LENGTHS = (4, 5, 8, 12, 14)  # the lengths cv.initUndistortRectifyMap accepts


@dataclasses.dataclass(frozen=True)
class StereoCalibration:
    """Intrinsics and relative pose of a stereo camera pair.

    Attributes
    ----------
    camera_matrix_left, camera_matrix_right : numpy.ndarray, shape (3, 3), float64, pixels
        Pinhole intrinsics ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``.
    dist_left, dist_right : numpy.ndarray, shape (K,), float64
        OpenCV distortion coefficients (K in 4, 5, 8, 12, 14).
    rotation : numpy.ndarray, shape (3, 3), float64
        ``R`` of ``X_right = R X_left + T``.
    translation_mm : numpy.ndarray, shape (3,), float64, millimetres
        ``T`` of the same relation.
    source : str
        File the calibration was read from ("" when built in code).
    """

    camera_matrix_left: np.ndarray
    dist_left: np.ndarray
    camera_matrix_right: np.ndarray
    dist_right: np.ndarray
    rotation: np.ndarray
    translation_mm: np.ndarray
    source: str = ""

    def __post_init__(self) -> None:
        where = self.source or "StereoCalibration"
        for name in ("camera_matrix_left", "camera_matrix_right", "rotation"):
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.shape != (3, 3):
                raise InputError(f"{where}: {name} must be a 3x3 matrix, got shape {value.shape}")
            if not np.all(np.isfinite(value)):
                row, col = (int(i) for i in np.argwhere(~np.isfinite(value))[0])
                raise InputError(f"{where}: {name} holds a non-finite value ({value[row, col]}) at row {row}, "
                                 f"column {col}")
            object.__setattr__(self, name, value)
        for name in ("dist_left", "dist_right"):
            value = np.asarray(getattr(self, name), dtype=np.float64).reshape(-1)
            if value.size not in _DIST_LENGTHS or not np.all(np.isfinite(value)):
                raise InputError(f"{where}: {name} must hold 4, 5, 8, 12 or 14 finite coefficients, got {value.size}")
            object.__setattr__(self, name, value)
        t = np.asarray(self.translation_mm, dtype=np.float64).reshape(-1)
        if t.size != 3 or not np.all(np.isfinite(t)):
            raise InputError(f"{where}: translation must be a finite 3-vector, got {t.size} values")
        object.__setattr__(self, "translation_mm", t)
        for name in ("camera_matrix_left", "camera_matrix_right"):
            k = getattr(self, name)
            if k[0, 0] <= 0 or k[1, 1] <= 0:
                raise InputError(f"{where}: {name} has a non-positive focal length ({k[0, 0]}, {k[1, 1]})")
        r = self.rotation
        if not np.allclose(r @ r.T, np.eye(3), atol=1e-3) or np.linalg.det(r) < 0:
            raise InputError(f"{where}: rotation is not a rotation matrix (R R^T != I or det < 0)")
        b = self.baseline_mm
        if not MIN_BASELINE_MM <= b <= MAX_BASELINE_MM:
            raise InputError(
                f"{where}: baseline {b:.4g} mm is outside [{MIN_BASELINE_MM}, {MAX_BASELINE_MM}] mm; "
                f"is the translation T in the file's unit? (OpenCV YAML files give T in mm, STIR calib.json "
                f"in m; a zero T means the two cameras are one)")

    @property
    def baseline_mm(self) -> float:
        """Distance between the camera centres, ``||T||``, millimetres."""
        return float(np.linalg.norm(self.translation_mm))


def load_calibration(path, *, translation_unit: str | None = None) -> StereoCalibration:
    """Read a stereo calibration file (OpenCV FileStorage YAML/XML or STIR ``calib.json``).

    Parameters
    ----------
    path : str or path-like
        ``.yaml``/``.yml``/``.xml`` (keys ``M1 D1 M2 D2 R T``) or ``.json``
        (STIR keys, see the module docstring).
    translation_unit : {"mm", "cm", "m"}, optional
        Unit of the stored translation. Default: ``"mm"`` for OpenCV files,
        ``"m"`` for STIR ``calib.json``.

    Returns
    -------
    StereoCalibration

    Raises
    ------
    InputError
        Unreadable file, unknown extension, missing keys (named), wrong
        shapes, or an implausible baseline.
    FileNotFoundError
        If ``path`` does not exist.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"calibration file {p} does not exist")
    if translation_unit is not None and translation_unit not in TRANSLATION_UNITS_TO_MM:
        raise ValueError(f"translation_unit must be one of {', '.join(TRANSLATION_UNITS_TO_MM)}, "
                         f"got {translation_unit!r}")
    suffix = p.suffix.lower()
    if suffix == ".json":
        return _load_stir_json(p, translation_unit or "m")
    if suffix in (".yaml", ".yml", ".xml"):
        return _load_opencv(p, translation_unit or "mm")
    raise InputError(f"calibration file {p}: unknown extension {p.suffix!r}; "
                     f"expected .yaml/.yml/.xml (OpenCV M1 D1 M2 D2 R T) or .json (STIR calib.json)")


def _load_opencv(path: Path, unit: str) -> StereoCalibration:
    with open(path, "rb") as fh:
        head = fh.read(16).lstrip()
    if path.suffix.lower() in (".yaml", ".yml") and not head.startswith(b"%YAML"):
        # plain YAML (e.g. a rectify.yaml with P1 P2 Q) makes OpenCV's parser fail inside the binding
        raise InputError(f"calibration file {path}: not an OpenCV FileStorage file (no '%YAML' header); "
                         f"expected the keys M1 D1 M2 D2 R T")
    try:
        fs = cv.FileStorage(str(path), cv.FILE_STORAGE_READ)
    except (cv.error, SystemError) as exc:  # the binding wraps some parser errors in SystemError
        raise InputError(f"calibration file {path}: not an OpenCV FileStorage file ({_first_line(exc)})") from exc
    if not fs.isOpened():
        raise InputError(f"calibration file {path}: OpenCV cannot open it as FileStorage")
    try:
        values = {}
        missing = []
        for key in _OPENCV_KEYS:
            node = fs.getNode(key)
            if node.empty() or node.isNone():
                missing.append(key)
                continue
            try:
                mat = node.mat()
            except cv.error as exc:  # an !!opencv-matrix whose data are not plain numbers
                raise InputError(f"calibration file {path}: key {key} is not a numeric !!opencv-matrix "
                                 f"({_first_line(exc)})") from None
            if mat is None:
                raise InputError(f"calibration file {path}: key {key} is not an !!opencv-matrix")
            values[key] = np.asarray(mat, dtype=np.float64)
    finally:
        fs.release()
    if missing:
        raise InputError(f"calibration file {path}: missing key(s) {', '.join(missing)} "
                         f"(an OpenCV stereo calibration needs {' '.join(_OPENCV_KEYS)})")
    _check_shapes(path, {"M1": (values["M1"], "3x3"), "M2": (values["M2"], "3x3"),
                         "R": (values["R"], "3x3|rodrigues"), "T": (values["T"], "3"),
                         "D1": (values["D1"], "dist"), "D2": (values["D2"], "dist")})
    return StereoCalibration(
        camera_matrix_left=values["M1"], dist_left=values["D1"],
        camera_matrix_right=values["M2"], dist_right=values["D2"],
        rotation=_as_rotation(values["R"]),
        translation_mm=values["T"].reshape(-1) * TRANSLATION_UNITS_TO_MM[unit],
        source=str(path),
    )


def _load_stir_json(path: Path, unit: str) -> StereoCalibration:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"calibration file {path}: not valid JSON ({_first_line(exc)})") from exc
    if not isinstance(data, dict):
        raise InputError(f"calibration file {path}: expected a JSON object with keys {', '.join(_STIR_KEYS)}")
    missing = [k for k in _STIR_KEYS if k not in data]
    if missing:
        raise InputError(f"calibration file {path}: missing key(s) {', '.join(missing)} "
                         f"(a STIR calib.json needs {', '.join(_STIR_KEYS)})")
    values = {}
    for key in _STIR_KEYS:
        try:
            values[key] = np.asarray(data[key], dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise InputError(f"calibration file {path}: key {key} is not a numeric (nested) list") from exc
    _check_shapes(path, {"leftcameramat": (values["leftcameramat"], "3x3"),
                         "rightcameramat": (values["rightcameramat"], "3x3"),
                         "rotation": (values["rotation"], "3x3|rodrigues"),
                         "translation": (values["translation"], "3"),
                         "leftdistortioncoeffs": (values["leftdistortioncoeffs"], "dist"),
                         "rightdistortioncoeffs": (values["rightdistortioncoeffs"], "dist")})
    return StereoCalibration(
        camera_matrix_left=values["leftcameramat"], dist_left=values["leftdistortioncoeffs"],
        camera_matrix_right=values["rightcameramat"], dist_right=values["rightdistortioncoeffs"],
        rotation=_as_rotation(values["rotation"]),
        translation_mm=values["translation"].reshape(-1) * TRANSLATION_UNITS_TO_MM[unit],
        source=str(path),
    )


def _check_shapes(path: Path, items: dict) -> None:
    for key, (value, kind) in items.items():
        ok = {
            "3x3": value.shape == (3, 3),
            "3x3|rodrigues": value.shape == (3, 3) or value.size == 3,
            "3": value.size == 3,
            "dist": value.size in _DIST_LENGTHS and (value.ndim == 1 or min(value.shape) == 1),
        }[kind]
        if not ok:
            expected = {"3x3": "a 3x3 matrix", "3x3|rodrigues": "a 3x3 matrix or a Rodrigues 3-vector",
                        "3": "a 3-vector", "dist": "4, 5, 8, 12 or 14 distortion coefficients"}[kind]
            raise InputError(f"calibration file {path}: {key} must be {expected}, got shape {value.shape}")


def _as_rotation(value: np.ndarray) -> np.ndarray:
    if value.shape == (3, 3):
        return value
    rot, _ = cv.Rodrigues(value.reshape(3, 1))
    return rot


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


#: A calibration fits a view when both principal points lie within this fraction of the view's
#: width / height from its centre (real cameras: a few percent; a calibration made at twice the
#: size puts them near the far corner).
PRINCIPAL_POINT_MAX_OFFSET_FRAC = 0.25


def check_calibration_fits(calib: StereoCalibration, image_size_wh: tuple[int, int]) -> None:
    """Refuse a calibration made for another image size (its principal points far from the view's centre).

    Calibration files (OpenCV YAML, STIR ``calib.json``) do not store the image
    size, so the test is the principal point ``(cx, cy)`` of each camera: it
    must lie within ``PRINCIPAL_POINT_MAX_OFFSET_FRAC`` of the width and height
    from the centre of the ``W x H`` view.

    Parameters
    ----------
    calib : StereoCalibration
    image_size_wh : (int, int)
        Size of each unrectified view, pixels.

    Raises
    ------
    InputError
        Naming the sizes and the size the calibration looks made for (``2 cx x 2 cy``).
    """
    w, h = image_size_wh
    for side, k in (("left", calib.camera_matrix_left), ("right", calib.camera_matrix_right)):
        cx, cy = float(k[0, 2]), float(k[1, 2])
        if (abs(cx - w / 2.0) > PRINCIPAL_POINT_MAX_OFFSET_FRAC * w
                or abs(cy - h / 2.0) > PRINCIPAL_POINT_MAX_OFFSET_FRAC * h):
            raise InputError(
                f"{calib.source or 'calibration'} does not fit the {w}x{h} views: the {side} camera's principal "
                f"point ({cx:.0f}, {cy:.0f}) is far from the image centre ({w / 2:.0f}, {h / 2:.0f}); it looks "
                f"made for about {2 * cx:.0f}x{2 * cy:.0f} images")


class StereoRectifier:
    """Undistort and rectify stereo pairs with maps built once (``cv.stereoRectify``).

    Parameters
    ----------
    calib : StereoCalibration
    image_size_wh : (int, int)
        Width and height of each (unrectified) view, pixels.
    alpha : float, keyword-only
        Free scaling of ``cv.stereoRectify`` in [0, 1] (0: only valid pixels,
        1: all source pixels kept), or -1 for OpenCV's default.
    zero_disparity : bool, keyword-only
        ``CALIB_ZERO_DISPARITY``: give both rectified cameras the same
        principal point, so that ``doffs_px = 0`` (default True).

    Attributes
    ----------
    R1, R2 : numpy.ndarray, shape (3, 3), float64
        Rectifying rotations of the left and right camera.
    P1, P2 : numpy.ndarray, shape (3, 4), float64
        Rectified projection matrices (pixels; ``P2[0, 3] = -f B``).
    Q : numpy.ndarray, shape (4, 4), float64
        Disparity-to-depth reprojection matrix (``cv.reprojectImageTo3D``).
    focal_px : float
        Rectified focal length ``f``, pixels.
    baseline_mm : float
        Rectified baseline ``B = -P2[0, 3] / P2[0, 0]``, millimetres.
    doffs_px : float
        ``cx2 - cx1`` of the rectified cameras, pixels (``Z = f B / (d + doffs)``).
    valid_roi_left, valid_roi_right : (int, int, int, int)
        ``(x, y, w, h)`` of the all-valid pixels in each rectified view.
    """

    def __init__(self, calib: StereoCalibration, image_size_wh: tuple[int, int], *, alpha: float = 0.0,
                 zero_disparity: bool = True) -> None:
        if not isinstance(calib, StereoCalibration):
            raise TypeError(f"calib must be a StereoCalibration, got {type(calib).__name__}")
        size = tuple(int(v) for v in image_size_wh)
        if len(size) != 2 or min(size) < 2:
            raise ValueError(f"image_size_wh must be (width, height) >= 2, got {image_size_wh!r}")
        if not (alpha == -1 or 0.0 <= alpha <= 1.0):
            raise ValueError(f"alpha must be in [0, 1] or -1, got {alpha!r}")
        self.calib = calib
        self.image_size_wh = size
        check_calibration_fits(calib, size)
        flags = cv.CALIB_ZERO_DISPARITY if zero_disparity else 0
        r1, r2, p1, p2, q, roi1, roi2 = cv.stereoRectify(
            calib.camera_matrix_left, calib.dist_left, calib.camera_matrix_right, calib.dist_right,
            size, calib.rotation, calib.translation_mm.reshape(3, 1), flags=flags, alpha=float(alpha))
        self.R1, self.R2, self.P1, self.P2, self.Q = r1, r2, p1, p2, q
        self.valid_roi_left = tuple(int(v) for v in roi1)
        self.valid_roi_right = tuple(int(v) for v in roi2)
        # fixed-point maps (CV_16SC2) make cv.remap about twice as fast as float maps
        self._maps_left = cv.initUndistortRectifyMap(calib.camera_matrix_left, calib.dist_left, r1, p1, size,
                                                     cv.CV_16SC2)
        self._maps_right = cv.initUndistortRectifyMap(calib.camera_matrix_right, calib.dist_right, r2, p2, size,
                                                      cv.CV_16SC2)
        self._inverse_left: tuple[np.ndarray, np.ndarray] | None = None
        if abs(p2[1, 3]) > 1e-6 * abs(p2[0, 3]):
            raise InputError(f"{calib.source or 'calibration'}: the cameras are stacked vertically "
                             f"(P2[1, 3] != 0); only side-by-side stereo is supported")

    @property
    def focal_px(self) -> float:
        return float(self.P1[0, 0])

    @property
    def baseline_mm(self) -> float:
        return float(-self.P2[0, 3] / self.P2[0, 0])

    @property
    def doffs_px(self) -> float:
        return float(self.P2[0, 2] - self.P1[0, 2])

    def rectify(self, left_bgr: np.ndarray, right_bgr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Undistort and rectify one stereo pair.

        Parameters
        ----------
        left_bgr, right_bgr : numpy.ndarray, shape (H, W, 3) or (H, W), uint8
            The two views at the calibrated size ``(W, H) = image_size_wh``.

        Returns
        -------
        left_r, right_r : numpy.ndarray, same shape and dtype as the inputs
            Rectified views; corresponding points lie on the same row.
        """
        w, h = self.image_size_wh
        for name, img in (("left_bgr", left_bgr), ("right_bgr", right_bgr)):
            check_frame(img, name)
            if img.shape[:2] != (h, w):
                raise InputError(f"{name} is {img.shape[1]}x{img.shape[0]}, but the rectifier was built for {w}x{h}")
        left_r = cv.remap(left_bgr, *self._maps_left, cv.INTER_LINEAR)
        right_r = cv.remap(right_bgr, *self._maps_right, cv.INTER_LINEAR)
        return left_r, right_r

    def rectify_points_left(self, pts_xy) -> np.ndarray:
        """Map points of the original left view into the rectified left view.

        Parameters
        ----------
        pts_xy : array_like, shape (N, 2), pixels

        Returns
        -------
        numpy.ndarray, shape (N, 2), float32, pixels
        """
        pts = as_points_xy(pts_xy, "pts_xy").reshape(-1, 1, 2)
        out = cv.undistortPoints(pts, self.calib.camera_matrix_left, self.calib.dist_left, R=self.R1, P=self.P1)
        return out.reshape(-1, 2).astype(np.float32)

    def points_xyz_mm(self, pts_xy, disparity_px) -> np.ndarray:
        """3D positions in the rectified left camera frame, mm, of rectified-left pixels with their disparities.

        :func:`~amfst_cv.stereo.sparse_depth.points_xyz_mm` with this camera's ``f``, ``B``, ``(cx, cy)``
        and ``doffs``; shape ``(N, 3)`` float32, NaN where the disparity is NaN.
        """
        from .sparse_depth import points_xyz_mm

        return points_xyz_mm(pts_xy, disparity_px, focal_px=self.focal_px, baseline_mm=self.baseline_mm,
                             cx_px=float(self.P1[0, 2]), cy_px=float(self.P1[1, 2]), doffs_px=self.doffs_px)

    def unrectify_points_left(self, pts_xy) -> np.ndarray:
        """Map points of the rectified left view back into the original (distorted) left view.

        The inverse of :meth:`rectify_points_left`: a rectified pixel is a ray
        ``P1^-1 (u, v, 1)`` of the rectified camera, rotated back by ``R1^T`` and
        projected with the left camera's intrinsics and distortion.

        Parameters
        ----------
        pts_xy : array_like, shape (N, 2), pixels

        Returns
        -------
        numpy.ndarray, shape (N, 2), float32, pixels
        """
        pts = as_points_xy(pts_xy, "pts_xy").astype(np.float64)
        f, cx, cy = self.P1[0, 0], self.P1[0, 2], self.P1[1, 2]
        rays = np.stack([(pts[:, 0] - cx) / f, (pts[:, 1] - cy) * self.P1[0, 0] / (self.P1[1, 1] * f),
                         np.ones(len(pts))], axis=1)
        rays = rays @ self.R1  # R1^T applied to column vectors
        out, _ = cv.projectPoints(rays.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), self.calib.camera_matrix_left,
                                  self.calib.dist_left)
        return out.reshape(-1, 2).astype(np.float32)

    def unrectify_left(self, image: np.ndarray, *, interpolation: int = cv.INTER_NEAREST) -> np.ndarray:
        """Resample an image of the rectified left view back into the original left view.

        Used to bring a depth map or mask computed on rectified frames to the
        frames the tracker sees. The inverse map (each original pixel's
        position in the rectified view, ``cv.undistortPoints`` with ``R1, P1``)
        is built on the first call.

        Parameters
        ----------
        image : numpy.ndarray, shape (H, W) or (H, W, C)
            Rectified-left image (any dtype ``cv.remap`` takes: uint8, float32, ...).
        interpolation : int, keyword-only
            OpenCV interpolation flag (nearest by default, right for masks;
            use ``cv.INTER_LINEAR`` for images).

        Returns
        -------
        numpy.ndarray, same shape and dtype as ``image``
            Pixels that fall outside the rectified view are 0 (NaN for float input).
        """
        w, h = self.image_size_wh
        if not isinstance(image, np.ndarray) or image.shape[:2] != (h, w):
            raise ValueError(f"image must be a {w}x{h} array, got {getattr(image, 'shape', type(image).__name__)}")
        if self._inverse_left is None:
            xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
            grid = np.stack([xs.ravel(), ys.ravel()], axis=1).reshape(-1, 1, 2)
            rect = cv.undistortPoints(grid, self.calib.camera_matrix_left, self.calib.dist_left,
                                      R=self.R1, P=self.P1).reshape(h, w, 2)
            self._inverse_left = (np.ascontiguousarray(rect[..., 0]), np.ascontiguousarray(rect[..., 1]))
        border = math.nan if image.dtype.kind == "f" else 0
        return cv.remap(image, *self._inverse_left, interpolation, borderMode=cv.BORDER_CONSTANT,
                        borderValue=border)
