"""Camera calibration with OpenCV: intrinsics from chessboard or ChArUco images, base pose from known points or an
ArUco marker."""

from __future__ import annotations

import cv2
import numpy as np

from cosserat.validation import as_count, as_float_array, as_image_uint8, as_point_array, as_positive

from ._checks import as_intrinsics, as_rgb


def chessboard_points(board: tuple[int, int], square: float) -> np.ndarray:
    """Return the (cols*rows, 3) inner-corner positions (m) of a chessboard in its own plane (z = 0)."""
    cols, rows = _pair("board (inner corners)", board, 2)
    square = as_positive("square", square)
    g = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2).astype(np.float64) * square
    return np.hstack([g, np.zeros((len(g), 1))])


def find_chessboard(image, board: tuple[int, int]) -> np.ndarray | None:
    """Return the (cols*rows, 2) sub-pixel inner corners found in an image, or None if the board is not found."""
    gray = _gray(image)
    ok, corners = cv2.findChessboardCorners(gray, (int(board[0]), int(board[1])),
                                            cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok:
        return None
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
    corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), crit)
    return corners.reshape(-1, 2).astype(np.float64)


def calibrate_intrinsics(images, board: tuple[int, int], square: float, with_distortion: bool = True):
    """Return (K (3, 3), dist (5,), rms px, n_used) from chessboard images (H, W[, 3]) of a known board.

    board: inner corners (cols, rows); square: side in metres. Needs the board found in >= 3 images.
    """
    obj = chessboard_points(board, square)

    def detect(image):
        corners = find_chessboard(image, board)
        return None if corners is None else (obj, corners)

    return _calibrate_views(images, detect, "chessboard", "", with_distortion)


def _gray(image) -> np.ndarray:
    """uint8 grayscale of an RGB (H, W, 3) or grayscale (H, W) image."""
    img = np.asarray(image)
    if img.ndim == 3:
        return cv2.cvtColor(as_rgb("image", img), cv2.COLOR_RGB2GRAY)
    if img.ndim != 2 or min(img.shape) < 1:
        raise ValueError(f"image must be an (H, W) grayscale or (H, W, 3) RGB image, got shape {img.shape}")
    return as_image_uint8("image", img)


def _calibrate_views(images, detect, what: str, criterion: str, with_distortion: bool):
    """Calibrate from the views where ``detect(image)`` finds (board points (N, 3), pixels (N, 2)); >= 3 needed."""
    if images is None or isinstance(images, (str, bytes)) or not hasattr(images, "__iter__"):
        raise ValueError(f"images must be a list of (H, W[, 3]) images, got {type(images).__name__}")
    images = list(images)
    if not images:
        raise ValueError(f"images is empty: need at least 3 {what} views")
    objs, imgs, size = [], [], None
    for i, im in enumerate(images):
        arr = np.asarray(im)
        if arr.ndim not in (2, 3) or min(arr.shape[:2]) < 1 or not np.issubdtype(arr.dtype, np.number):
            raise ValueError(f"images[{i}] must be an (H, W[, 3]) numeric image, got {type(im).__name__} of shape "
                             f"{arr.shape}")
        size = (arr.shape[1], arr.shape[0])
        found = detect(arr)
        if found is not None:
            objs.append(np.asarray(found[0], np.float32))
            imgs.append(np.asarray(found[1], np.float32))
    if len(objs) < 3:
        raise ValueError(f"{what} found{criterion} in only {len(objs)} of {len(images)} images; need at least 3")
    return _calibrate(objs, imgs, size, with_distortion)


def _calibrate(objs, imgs, size, with_distortion: bool):
    """cv2.calibrateCamera on matched board points; returns (K, dist (5,), rms px, n_views)."""
    flags = 0 if with_distortion else (cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 |
                                       cv2.CALIB_FIX_K3)
    rms, K, dist, _, _ = cv2.calibrateCamera(objs, imgs, size, None, None, flags=flags)
    return K, dist.reshape(-1)[:5], float(rms), len(objs)


def charuco_board(squares: tuple[int, int], square: float, marker: float, dictionary: str = "DICT_4X4_50"):
    """Return a cv2.aruco.CharucoBoard of (cols, rows) squares of side ``square`` (m) with markers of side ``marker`` (m).

    Its corners lie in the board plane (z = 0) with the origin at the outer corner of the first square.
    """
    cols, rows = _pair("squares", squares, 3)
    square = as_positive("square", square)
    marker = as_positive("marker", marker)
    if marker >= square:
        raise ValueError(f"marker ({marker} m) must be smaller than square ({square} m)")
    d = _dictionary(dictionary)
    if cols * rows // 2 > d.bytesList.shape[0]:
        raise ValueError(f"squares {cols}x{rows} need {cols * rows // 2} markers, more than the {d.bytesList.shape[0]} "
                         f"of dictionary {dictionary!r}: choose a larger dictionary")
    return cv2.aruco.CharucoBoard((cols, rows), square, marker, d)


def _pair(name: str, value, minimum: int) -> tuple[int, int]:
    """(cols, rows) counts >= minimum from a pair, or ValueError naming ``name``."""
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != 2:
        raise ValueError(f"{name} must be a pair (cols, rows), got {value!r}")
    if any(not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < minimum for v in value):
        raise ValueError(f"{name} must be at least {minimum}x{minimum} (two integers), got {value!r}")
    return int(value[0]), int(value[1])


def charuco_image(board, pixels_per_square: int = 60, margin: int = 30) -> np.ndarray:
    """Return a printable uint8 image of a ChArUco board: exactly ``pixels_per_square`` per square inside ``margin`` px.

    Example
    -------
    >>> img = charuco_image(charuco_board((5, 4), 0.03, 0.022), pixels_per_square=40, margin=10)
    >>> img.shape
    (180, 220)
    """
    _check_board(board)
    pixels_per_square = as_count("pixels_per_square", pixels_per_square, 8, 2000)
    margin = as_count("margin", margin, 0, 10_000)
    cols, rows = board.getChessboardSize()
    size = (int(cols * pixels_per_square + 2 * margin), int(rows * pixels_per_square + 2 * margin))
    return board.generateImage(size, marginSize=int(margin), borderBits=1)


def _check_board(board) -> None:
    """Raise ValueError naming ``board`` unless it is a cv2.aruco.CharucoBoard (see charuco_board)."""
    if not isinstance(board, cv2.aruco.CharucoBoard):
        raise ValueError(f"board must be a ChArUco board (shape.calibration.charuco_board), got "
                         f"{type(board).__name__}")


def find_charuco(image, board, min_corners: int = 6):
    """Return (board points (N, 3) m, pixels (N, 2)) of the ChArUco corners seen in an image, or None if < min_corners.

    Unlike a chessboard, a ChArUco board need not be fully in view: every corner is identified by its markers.
    """
    _check_board(board)
    min_corners = as_count("min_corners", min_corners, 4)
    gray = _gray(image)
    corners, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(gray)
    if ids is None or len(ids) < min_corners:
        return None
    obj, pix = board.matchImagePoints(corners, ids)
    return obj.reshape(-1, 3).astype(np.float64), pix.reshape(-1, 2).astype(np.float64)


def calibrate_intrinsics_charuco(images, board, with_distortion: bool = True, min_corners: int = 6):
    """Return (K (3, 3), dist (5,), rms px, n_used) from images (H, W[, 3]) of a ChArUco board (see charuco_board).

    Views with fewer than ``min_corners`` identified corners are skipped; needs at least 3 usable views.
    """
    _check_board(board)
    return _calibrate_views(images, lambda image: find_charuco(image, board, min_corners), "ChArUco board",
                            f" (>= {min_corners} corners)", with_distortion)


def pose_from_points(points_B, pixels, K, dist=None):
    """Return (R_CB (3, 3), t_CB (3,)) from >= 4 known points (N, 3) in B (m) and their pixels (N, 2) (solvePnP)."""
    P = as_point_array("points_B", points_B)
    uv = as_float_array("pixels", pixels)
    if uv.ndim != 2 or uv.shape[1] != 2 or not np.all(np.isfinite(uv)):
        raise ValueError(f"pixels must be finite (N, 2) pixel coordinates, got shape {uv.shape}"
                         + ("" if uv.ndim != 2 or uv.shape[1] != 2 else " with NaN or inf"))
    if len(P) < 4 or len(P) != len(uv):
        raise ValueError(f"need >= 4 matching points and pixels, got {len(P)} points and {len(uv)} pixels")
    _check_spread("points_B", P, 3)
    _check_spread("pixels", uv, 2)
    K = as_intrinsics("K", K)
    d = _distortion(dist)
    ok, rvec, tvec = cv2.solvePnP(P, uv, K, d, flags=cv2.SOLVEPNP_ITERATIVE if len(P) >= 6 else cv2.SOLVEPNP_SQPNP)
    if not ok:
        raise ValueError("solvePnP failed: points degenerate or inconsistent with the pixels")
    ok, rvec, tvec = cv2.solvePnP(P, uv, K, d, rvec, tvec, useExtrinsicGuess=True, flags=cv2.SOLVEPNP_ITERATIVE)
    R, _ = cv2.Rodrigues(rvec)
    return R, tvec.reshape(3)


def _check_spread(name: str, X: np.ndarray, dim: int) -> None:
    """Raise ValueError naming ``name`` unless points X (N, dim) span at least a plane (3-D) or a line pair (2-D):
    identical or collinear points give no pose."""
    sv = np.linalg.svd(X - X.mean(axis=0), compute_uv=False)
    scale = max(float(np.abs(X).max()), 1e-300)
    if sv[0] <= 1e-9 * scale or sv[1] <= 1e-9 * scale:
        raise ValueError(f"{name} are identical or collinear ({len(X)} of them): they determine no pose")


def _distortion(dist) -> np.ndarray:
    """OpenCV distortion coefficients (4, 5, 8, 12 or 14 finite numbers) or zeros for None."""
    if dist is None:
        return np.zeros(5)
    d = as_float_array("dist", dist).reshape(-1)
    if d.size not in (4, 5, 8, 12, 14) or not np.all(np.isfinite(d)):
        raise ValueError(f"dist must be 4, 5, 8, 12 or 14 finite OpenCV distortion coefficients, got {d.size}")
    return d


def _dictionary(name: str):
    if not hasattr(cv2.aruco, name):
        raise ValueError(f"unknown ArUco dictionary {name!r}")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


def marker_image(marker_id: int, pixels: int = 200, dictionary: str = "DICT_4X4_50") -> np.ndarray:
    """Return an (pixels, pixels) uint8 image of ArUco marker ``marker_id`` (0 … the dictionary's size − 1; pixels at
    least the marker's cells and border) to print, or to render in tests."""
    d = _dictionary(dictionary)
    n = int(d.bytesList.shape[0])
    marker_id = as_count("marker_id", marker_id, 0, n - 1)
    bits = int(d.markerSize) + 2
    pixels = as_count("pixels", pixels, bits, 10_000)
    return cv2.aruco.generateImageMarker(d, marker_id, pixels)


def marker_pose(image, K, marker_length: float, marker_id: int | None = None, dictionary: str = "DICT_4X4_50",
                dist=None, R_BM=None, t_BM=None):
    """Return (R_CB, t_CB) from one ArUco marker of side marker_length (m) seen in an image.

    The marker frame M has its origin at the marker centre, x right, y up on the printed marker, z out
    of it; (R_BM, t_BM) place it in B (x_B = R_BM x_M + t_BM); without them B = M.
    """
    gray = _gray(image)
    L = as_positive("marker_length", marker_length)
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    det = cv2.aruco.ArucoDetector(_dictionary(dictionary), params)
    corners, ids, _ = det.detectMarkers(gray)
    if ids is None or len(ids) == 0:
        raise ValueError("no ArUco marker found in the image")
    ids = ids.reshape(-1)
    k = 0 if marker_id is None else np.flatnonzero(ids == marker_id)
    if marker_id is not None:
        if k.size == 0:
            raise ValueError(f"marker {marker_id} not found (found {ids.tolist()})")
        k = int(k[0])
    obj = np.array([[-L / 2, L / 2, 0], [L / 2, L / 2, 0], [L / 2, -L / 2, 0], [-L / 2, -L / 2, 0]])
    K = as_intrinsics("K", K)
    d = _distortion(dist)
    ok, rvec, tvec = cv2.solvePnP(obj, corners[k].reshape(4, 2).astype(np.float64), K, d,
                                  flags=cv2.SOLVEPNP_IPPE_SQUARE)
    if not ok:
        raise ValueError("solvePnP failed on the marker corners")
    R_CM, _ = cv2.Rodrigues(rvec)
    t_CM = tvec.reshape(3)
    if R_BM is None:
        return R_CM, t_CM
    R_BM = np.asarray(R_BM, dtype=float)
    t_BM = np.asarray(t_BM, dtype=float).reshape(3)
    R_CB = R_CM @ R_BM.T
    return R_CB, t_CM - R_CB @ t_BM
