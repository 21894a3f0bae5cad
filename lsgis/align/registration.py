"""Frame-pair registration: features, matches, a robust homography, checks.

Steps 1-2 of ``lsgis optimize`` (seed sections 3.2.1-3.2.2): predict which
frames overlap from the navigation (:func:`candidate_pairs`), then register
each pair (:func:`register_pairs`): features in both frames, a ratio test, a
robust homography, and the seed's checks (enough inliers, a proper rotation,
a minimum overlap). A pair that fails a check is *data*, not an exception:
every pair gets ``accepted`` and a ``reason``.

Coordinates are docs/geometry.md's raster pixels (pixel centres at +0.5) of the
*ideal pinhole* camera: keypoints of a camera with lens distortion are
undistorted first, because the global alignment uses the pinhole homography
of :func:`lsgis.core.geometry.frame_homography`.

When the navigation predicts where frame ``a``'s points fall in frame ``b``
(the seed's "search within the navigation uncertainty"), a keypoint of ``a``
may only match keypoints of ``b`` within a radius of that prediction: the
radius is the navigation's position uncertainty in pixels. This is what
rejects false matches on repetitive texture, which the unguided ratio test
and RANSAC can agree on.
"""

from __future__ import annotations

import threading
import time
from collections import Counter, OrderedDict, deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Callable

import cv2
import numpy as np
import shapely

from lsgis.align.matches import Matches
from lsgis.core.camera import Camera, undistort_points
from lsgis.core.geometry import apply_homography, frame_homography, ground_sampling_distance, image_corners
from lsgis.core.navigation import Navigation
from lsgis.errors import OptionError
from lsgis.io.images import read_frame


def _keypoint_positions(keypoints, shape) -> np.ndarray:
    """OpenCV positions (pixel centres on integers) of keypoints whose ``pt`` is unbiased."""
    return np.array([k.pt for k in keypoints], dtype=np.float64).reshape(-1, 2)


@dataclass(frozen=True)
class Detector:
    """A feature detector/descriptor: a factory, the matching norm, keypoint positions.

    ``create(max_features)`` returns a fresh ``cv2.Feature2D`` (one is made
    per thread: OpenCV does not promise that one object is thread-safe).
    ``positions(keypoints, (rows, cols))`` returns their unbiased OpenCV
    pixel positions, shape (n, 2): some detectors report pyramid-level
    positions scaled without the half-pixel terms, a bias that reaches a
    pixel at coarse levels and doubles between frames 180 degrees apart.
    """

    create: Callable[[int], object]
    norm: int
    positions: Callable = _keypoint_positions


def _sift(n):
    # Precise upscaling maps index x to 2x; the default bilinear doubling
    # shifts every keypoint by +0.25 px (measured: 0.7 px between frames 180
    # degrees apart, where the shifts add up).
    return cv2.SIFT_create(nfeatures=n, enable_precise_upscale=True)


#: ORB's pyramid. Three levels span a scale change of 1.44, about the
#: checks' limit; eight (OpenCV's default) add coarse levels whose integer
#: corners cost accuracy: measured on 264 pairs, max error over the overlap
#: 1.9 px with 3 levels, 3.5 px with 4, 4.4 px with 8 (medians 0.43-0.52 px).
ORB_SCALE, ORB_LEVELS = 1.2, 3


def _orb(n):
    # The default 31-px border and patch would discard a third of a small frame.
    return cv2.ORB_create(nfeatures=n, scaleFactor=ORB_SCALE, nlevels=ORB_LEVELS, edgeThreshold=15,
                          patchSize=15)


def _orb_positions(keypoints, shape) -> np.ndarray:
    """ORB reports ``x_level * s`` at pyramid level ``s = 1.2**octave``; the
    level image is the frame resized to ``round(W / s)`` columns, so the
    frame position is ``(x_level + 0.5) * W / W_level - 0.5``.
    """
    pts = _keypoint_positions(keypoints, shape)
    s = ORB_SCALE ** np.array([k.octave for k in keypoints], dtype=np.float64)
    rows, cols = shape[:2]
    size = np.array([cols, rows], dtype=np.float64)
    # cvRound of a float quotient, as ORB sizes its levels.
    level = np.rint((size[None, :] / s[:, None]).astype(np.float32)).astype(np.float64)
    return (pts / s[:, None] + 0.5) * (size / level) - 0.5


def _akaze(n):
    make = getattr(cv2, "AKAZE_create", None) or getattr(getattr(cv2, "xfeatures2d", None), "AKAZE_create", None)
    if make is None:
        raise OptionError("detector", f"akaze: OpenCV {cv2.__version__} has no AKAZE (OpenCV 5 moved it to "
                          "opencv-contrib-python-headless); use sift or orb")
    # The default threshold (1e-3) finds a third of the keypoints on low-contrast seafloor.
    return make(threshold=1e-4)


#: Detectors by name (strategies as data, like rasterio's ``merge.MERGE_METHODS``).
DETECTORS = {
    "sift": Detector(_sift, cv2.NORM_L2),
    "orb": Detector(_orb, cv2.NORM_HAMMING, _orb_positions),
    "akaze": Detector(_akaze, cv2.NORM_HAMMING),
}

#: The detector a pair falls back to when its own finds too few matches or
#: inliers (different detectors fail on different textures: AKAZE's
#: nonlinear scale space keeps the faint grain of sand that SIFT's
#: difference of Gaussians loses, SIFT the fine rock texture AKAZE blurs).
FALLBACK_DETECTORS = {"sift": "akaze", "akaze": "sift", "orb": "sift"}


def _no_contrast(grey):
    return grey


def _clahe(grey):
    # Tiles of about 48 px: local enough to lift a dim corner of a vignetted
    # frame, large enough not to amplify JPEG blocks into features.
    tiles = (max(1, grey.shape[1] // 48), max(1, grey.shape[0] // 48))
    return cv2.createCLAHE(clipLimit=3.0, tileGridSize=tiles).apply(grey)


def local_normalise(grey: np.ndarray, sigma_px: float = 12.0) -> np.ndarray:
    """Local mean / standard deviation normalisation, float32 (what ECC compares).

    Subtracting a Gaussian-blurred copy and dividing by the local standard
    deviation removes the lamps' and the vignetting's slow pattern, which is
    fixed in the image and so differs between two views of the same seafloor.
    """
    g = grey.astype(np.float32)
    mean = cv2.GaussianBlur(g, (0, 0), sigma_px)
    d = g - mean
    std = np.sqrt(cv2.GaussianBlur(d * d, (0, 0), sigma_px))
    return d / (std + max(1.0, 0.05 * float(np.median(std))))


def _local(grey):
    return cv2.normalize(local_normalise(grey), None, 0, 255, cv2.NORM_MINMAX, cv2.CV_8U)


#: Contrast normalisations applied to the copy of a frame that features are
#: detected on (strategies as data). ``clahe``: contrast-limited adaptive
#: histogram equalisation; ``local``: local mean / std; ``none``.
CONTRAST = {"none": _no_contrast, "clahe": _clahe, "local": _local}

#: How an accepted link was made: each detector's name, or ``ecc`` (intensity
#: alignment from the navigation's prediction).
LINK_METHODS = tuple(DETECTORS) + ("ecc",)

#: Robust homography estimators of ``cv2.findHomography`` by name.
ROBUST_METHODS = {
    "ransac": cv2.RANSAC,
    "magsac": cv2.USAC_MAGSAC,
    "usac": cv2.USAC_ACCURATE,
}


@dataclass
class RegistrationOptions:
    """How pairs are registered and checked.

    Attributes
    ----------
    detector : str
        A key of :data:`DETECTORS`.
    max_features : int
        At most this many keypoints a frame (the strongest). Measured with
        SIFT on 987 pairs of 576 x 384 frames: 2000 features, max error over
        the overlap 0.11 px at 4.9 pairs/s; 1000, 0.20 px at 13.4 pairs/s;
        500, 0.42 px at 26.7 pairs/s; the same pairs accepted by all three.
    ratio : float
        Lowe's ratio test: best / second-best descriptor distance below this.
    robust : str
        A key of :data:`ROBUST_METHODS`. MAGSAC (default) matched RANSAC's
        accuracy with SIFT (median 0.04 px on 264 pairs, all three
        estimators) and with ORB's many outliers was 3x faster (44 against
        15 pairs/s) and more accurate (median 0.56 against 0.68 px).
    ransac_threshold : float
        Inlier distance of the robust fit, pixels.
    ransac_iterations : int
    min_inliers : int
        Fewer inliers reject the pair.
    max_scale_change : float
        The homography's scale at frame ``a``'s centre must lie within
        ``[1/m, m]`` (altitude changes between two frames are small).
    max_anisotropy : float
        Largest ratio of the homography's local singular values (a shear or
        squash beyond what tilt explains is a false fit).
    min_overlap : float
        Fraction of a frame the two frames must share (the seed: 10%).
    keep_points : int or None
        Inliers kept per accepted pair for the global alignment, spread over
        the overlap (the seed kept 8); ``None`` keeps all.
    nav_sigma_m : float
        Position uncertainty of the navigation, metres, for guided search.
    search_sigmas : float
        The guided search radius is this many ``nav_sigma_m``.
    cache_frames : int
        Frames whose features are kept in memory at once (1000 SIFT
        descriptors are 0.5 MB: 256 frames about 130 MB).
    contrast : str
        A key of :data:`CONTRAST`: how the copy features are detected on is
        normalised (the frame itself is untouched).
    fallback : bool
        A pair the detector cannot register (too few features, matches or
        inliers, or a failed check) is tried again with
        :data:`FALLBACK_DETECTORS`' choice, on copies normalised by
        ``fallback_contrast``.
    fallback_contrast : str
        A key of :data:`CONTRAST`. ``local`` (default): on a frame of sand
        with a faint grain, measured on nine pairs of a realistic render,
        AKAZE on the local mean/std copy registered all nine (0.4-1.2 px
        from the truth at the centre), AKAZE and SIFT on CLAHE none (8-17
        keypoints a frame), SIFT on ``local`` one.
    ecc : bool
        A pair still without enough features, with a navigation prediction,
        is aligned by intensity (``cv2.findTransformECC``, a homography,
        coarse to fine from the prediction), on locally normalised copies.
    ecc_min_correlation : float
        ECC's correlation coefficient must reach this.
    ecc_min_overlap : float
        ECC is tried only where the prediction shares this fraction of a frame.
    fallback_max_radius_px : float
        The fallback and ECC are tried only where the guided search radius is
        at most this: on low texture, a wide search lets noise agree (measured:
        sand frames pulled 1.4-3.9 m by false AKAZE links found within 460 px).
        Such pairs are marked ``deferred`` in the report, for a later round
        with better predictions.
    """

    detector: str = "sift"
    max_features: int = 1000
    ratio: float = 0.8
    robust: str = "magsac"
    ransac_threshold: float = 2.0
    ransac_iterations: int = 2000
    min_inliers: int = 15
    max_scale_change: float = 1.5
    max_anisotropy: float = 1.5
    min_overlap: float = 0.10
    keep_points: int | None = 8
    nav_sigma_m: float = 2.0
    search_sigmas: float = 3.0
    cache_frames: int = 256
    contrast: str = "clahe"
    fallback: bool = True
    fallback_contrast: str = "local"
    ecc: bool = True
    ecc_min_correlation: float = 0.45
    ecc_min_overlap: float = 0.3
    fallback_max_radius_px: float = 100.0

    @property
    def fallback_detector(self) -> str | None:
        """The detector of the second attempt, or None."""
        return FALLBACK_DETECTORS.get(self.detector) if self.fallback else None

    def check(self) -> "RegistrationOptions":
        """Raise :class:`~lsgis.errors.OptionError` on a bad value; returns self."""
        if self.detector not in DETECTORS:
            raise OptionError("detector", f"{self.detector!r} is not one of {', '.join(DETECTORS)}")
        DETECTORS[self.detector].create(1)  # an unavailable detector fails here, before any work
        for name in ("contrast", "fallback_contrast"):
            if getattr(self, name) not in CONTRAST:
                raise OptionError(name, f"{getattr(self, name)!r} is not one of {', '.join(CONTRAST)}")
        if not 0 < self.ecc_min_correlation <= 1:
            raise OptionError("ecc_min_correlation", f"must be in (0, 1], got {self.ecc_min_correlation!r}")
        if self.robust not in ROBUST_METHODS:
            raise OptionError("robust", f"{self.robust!r} is not one of {', '.join(ROBUST_METHODS)}")
        if not 0 < self.ratio <= 1:
            raise OptionError("ratio", f"must be in (0, 1], got {self.ratio!r}")
        if not 0 <= self.min_overlap <= 1:
            raise OptionError("min_overlap", f"must be a fraction in [0, 1], got {self.min_overlap!r}")
        if self.min_inliers < 4:
            raise OptionError("min_inliers", f"a homography needs at least 4, got {self.min_inliers!r}")
        if self.keep_points is not None and self.keep_points < 1:
            raise OptionError("keep_points", f"must be at least 1, got {self.keep_points!r}")
        for name in ("max_features", "ransac_iterations", "cache_frames"):
            if getattr(self, name) < 1:
                raise OptionError(name, f"must be at least 1, got {getattr(self, name)!r}")
        for name in ("ransac_threshold", "max_scale_change", "max_anisotropy", "search_sigmas"):
            if not getattr(self, name) > 0:
                raise OptionError(name, f"must be positive, got {getattr(self, name)!r}")
        if self.max_scale_change < 1 or self.max_anisotropy < 1:
            raise OptionError("max_scale_change and max_anisotropy must be at least 1")
        if not self.nav_sigma_m >= 0:
            raise OptionError("nav_sigma_m", f"must be >= 0 metres, got {self.nav_sigma_m!r}")
        return self


@dataclass
class Features:
    """Keypoints of one frame: ideal pinhole raster pixels and their descriptors."""

    points: np.ndarray
    descriptors: np.ndarray | None

    def __len__(self):
        return len(self.points)


@dataclass
class PairResult:
    """The registration of one pair ``a -> b``.

    ``H`` maps frame ``a``'s raster pixels to frame ``b``'s (``None`` when no
    homography was fitted); ``points_a`` are inliers of ``a`` kept for the
    global alignment, spread over the overlap, and ``points_b`` their images
    under ``H`` (empty unless accepted); ``reason`` is ``""`` for an accepted
    pair, else why it was rejected.
    """

    accepted: bool
    reason: str
    matches: int = 0
    inliers: int = 0
    overlap: float = float("nan")
    rms: float = float("nan")
    H: np.ndarray | None = None
    points_a: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    points_b: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    method: str = ""
    deferred: bool = False


@dataclass
class RegistrationReport:
    """Per-pair outcome of :func:`register_pairs`, aligned with its ``pairs``.

    Attributes
    ----------
    pairs : ndarray (P, 2)
    accepted : ndarray (P,) bool
    reason : ndarray (P,) of str
        ``""`` where accepted.
    matches : ndarray (P,) int
        Matches after the ratio test (and the guided search).
    inliers : ndarray (P,) int
    overlap : ndarray (P,) float
        Fraction of frame ``b`` covered by frame ``a`` under the fit (NaN if none).
    rms : ndarray (P,) float
        RMS inlier residual of the fit, pixels.
    H : ndarray (P, 3, 3)
        Fitted ``a -> b`` homographies, raster pixels; NaN where none.
    features_computed : int
        Frames whose features were computed (more than the frames involved
        when the cache was too small for the pair order).
    seconds : float
    method : ndarray (P,) of str
        How each accepted pair was registered (a key of :data:`DETECTORS`, or
        ``ecc``); ``""`` where rejected.
    deferred : ndarray (P,) bool
        Rejected pairs whose fallback was not tried because the search
        radius was too wide (``RegistrationOptions.fallback_max_radius_px``).
    """

    pairs: np.ndarray
    accepted: np.ndarray
    reason: np.ndarray
    matches: np.ndarray
    inliers: np.ndarray
    overlap: np.ndarray
    rms: np.ndarray
    H: np.ndarray
    features_computed: int = 0
    seconds: float = 0.0
    method: np.ndarray | None = None
    deferred: np.ndarray | None = None

    def __len__(self):
        return len(self.pairs)

    @property
    def pairs_per_second(self) -> float:
        return len(self.pairs) / self.seconds if self.seconds > 0 else float("inf")

    def reasons(self) -> dict:
        """Rejected pairs counted by the kind of reason (the text before any numbers)."""
        return dict(Counter(r.split(" (")[0] for r in self.reason if r))


# --- features ----------------------------------------------------------------------------------

def to_grey8(image: np.ndarray) -> np.ndarray:
    """A frame as 8-bit greyscale, what the detectors take.

    16-bit frames are stretched between their 0.1 and 99.9 percentiles:
    dividing by 257 would leave a dim 12-bit camera with a few grey levels.
    """
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    if image.dtype == np.uint8:
        return image
    lo, hi = np.percentile(image, [0.1, 99.9])
    scale = 255.0 / (hi - lo) if hi > lo else 0.0
    return np.clip((image.astype(np.float32) - lo) * scale, 0, 255).astype(np.uint8)


def detect_features(image: np.ndarray, camera: Camera, options: RegistrationOptions | None = None,
                    detector=None, detector_name: str | None = None, contrast: str | None = None) -> Features:
    """Keypoints and descriptors of one frame.

    Parameters
    ----------
    image : ndarray
        A decoded frame (:func:`lsgis.io.images.read_frame`).
    camera : Camera
    options : RegistrationOptions, optional
    detector : cv2.Feature2D, optional
        Reused when given (one per thread); else made from ``options``.
    detector_name : str, optional
        A key of :data:`DETECTORS` in place of ``options.detector``.
    contrast : str, optional
        A key of :data:`CONTRAST` in place of ``options.contrast``.

    Returns
    -------
    Features
        At most ``options.max_features`` keypoints, strongest first; none at
        all for a uniform frame.
    """
    options = options or RegistrationOptions()
    name = options.detector if detector_name is None else detector_name
    if detector is None:
        detector = DETECTORS[name].create(options.max_features)
    grey = CONTRAST[options.contrast if contrast is None else contrast](to_grey8(image))
    keypoints, descriptors = detector.detectAndCompute(grey, None)
    if descriptors is None or not keypoints:
        return Features(np.zeros((0, 2)), None)
    response = np.array([k.response for k in keypoints])
    keep = np.argsort(-response, kind="stable")[: options.max_features]
    pts = DETECTORS[name].positions([keypoints[i] for i in keep], grey.shape)
    # Ideal pinhole positions, then OpenCV pixel coordinates -> raster (pixel centres at +0.5).
    return Features(undistort_points(camera, pts) + 0.5, descriptors[keep])


# --- one pair ------------------------------------------------------------------------------------

def _ratio_matches(fa: Features, fb: Features, norm: int, ratio: float, mask=None):
    """Indices (ia, ib) of matches passing the ratio test (within ``mask`` when given)."""
    matcher = cv2.BFMatcher(norm)
    knn = matcher.knnMatch(fa.descriptors, fb.descriptors, k=2, mask=mask)
    ia, ib = [], []
    for m in knn:
        # With a search mask a keypoint may have a single candidate in its
        # radius: it is kept, and RANSAC judges it with the others.
        if (len(m) == 1 and mask is not None) or (len(m) == 2 and m[0].distance < ratio * m[1].distance):
            ia.append(m[0].queryIdx)
            ib.append(m[0].trainIdx)
    return np.array(ia, dtype=np.int64), np.array(ib, dtype=np.int64)


def _local_jacobian(H: np.ndarray, point) -> np.ndarray:
    """2x2 derivative of the homography ``H`` at ``point``."""
    x, y = point
    w = H[2, 0] * x + H[2, 1] * y + H[2, 2]
    u = (H[0, 0] * x + H[0, 1] * y + H[0, 2]) / w
    v = (H[1, 0] * x + H[1, 1] * y + H[1, 2]) / w
    return np.array([[H[0, 0] - u * H[2, 0], H[0, 1] - u * H[2, 1]],
                     [H[1, 0] - v * H[2, 0], H[1, 1] - v * H[2, 1]]]) / w


def check_homography(H: np.ndarray, camera: Camera, options: RegistrationOptions) -> tuple[str, float]:
    """The seed's checks on a fitted homography: proper rotation, scale, overlap.

    Returns
    -------
    (reason, overlap)
        ``reason`` is ``""`` when the homography passes; ``overlap`` is the
        fraction of frame ``b`` that frame ``a`` covers under ``H`` (NaN when
        not computed).
    """
    corners = image_corners(camera)
    w = H[2, :2] @ corners.T + H[2, 2]
    if np.any(w <= 0):
        return "degenerate homography (a frame corner maps to infinity)", float("nan")
    J = _local_jacobian(H, (camera.width / 2.0, camera.height / 2.0))
    det = np.linalg.det(J)
    if det <= 0:
        return "not a proper rotation (the fit mirrors the frame)", float("nan")
    scale = np.sqrt(det)
    m = options.max_scale_change
    if not 1.0 / m <= scale <= m:
        return f"scale change too large ({scale:.2f}, limit {m:g})", float("nan")
    s = np.linalg.svd(J, compute_uv=False)
    if s[0] / s[1] > options.max_anisotropy:
        return f"shear too large (singular values ratio {s[0] / s[1]:.2f}, limit {options.max_anisotropy:g})", \
            float("nan")
    mapped = shapely.Polygon(apply_homography(H[None], corners)[0])
    frame = shapely.Polygon(corners)
    overlap = shapely.area(shapely.intersection(mapped, frame)) / shapely.area(frame) if mapped.is_valid else 0.0
    if overlap < options.min_overlap:
        return f"overlap too small ({100 * overlap:.1f}%, need {100 * options.min_overlap:g}%)", float(overlap)
    return "", float(overlap)


def spread_subset(points: np.ndarray, k: int | None) -> np.ndarray:
    """Indices of ``k`` points spread over the set: farthest-point sampling.

    Starts from the point nearest the centroid, then repeatedly takes the
    point farthest from those chosen, so the subset spans the overlap as a
    well-conditioned constraint does.

    Examples
    --------
    >>> pts = np.array([[0, 0], [0.1, 0], [10, 0], [5, 0.1], [10, 0.1]], float)
    >>> sorted(spread_subset(pts, 3).tolist())
    [0, 2, 3]
    """
    n = len(points)
    if k is None or n <= k:
        return np.arange(n)
    chosen = [int(np.argmin(np.sum((points - points.mean(0)) ** 2, axis=1)))]
    dist = np.sum((points - points[chosen[0]]) ** 2, axis=1)
    for _ in range(k - 1):
        nxt = int(np.argmax(dist))
        chosen.append(nxt)
        dist = np.minimum(dist, np.sum((points - points[nxt]) ** 2, axis=1))
    return np.array(chosen)


def register_pair(fa: Features, fb: Features, camera: Camera, options: RegistrationOptions | None = None,
                  predicted_H: np.ndarray | None = None, radius_px: float | None = None,
                  detector_name: str | None = None) -> PairResult:
    """Register frame ``a`` to frame ``b`` from their features.

    Parameters
    ----------
    fa, fb : Features
    camera : Camera
    options : RegistrationOptions, optional
    predicted_H : ndarray (3, 3), optional
        The navigation's ``a -> b`` homography (raster pixels). With it, a
        keypoint of ``a`` matches only keypoints of ``b`` within ``radius_px``
        of its predicted position (guided search).
    radius_px : float, optional
        Required with ``predicted_H``.
    detector_name : str, optional
        The detector of the features, if not ``options.detector``.

    Returns
    -------
    PairResult
        Rejections are results with ``accepted=False`` and a reason, never exceptions.
    """
    options = options or RegistrationOptions()
    name = options.detector if detector_name is None else detector_name
    need = options.min_inliers
    if len(fa) < need or len(fb) < need:
        return PairResult(False, f"too few features ({len(fa)} and {len(fb)}, need {need})")
    mask = None
    if predicted_H is not None:
        if radius_px is None:
            raise OptionError("register_pair", "a predicted homography needs a search radius")
        expected = apply_homography(np.asarray(predicted_H, float)[None], fa.points)[0].astype(np.float32)
        b = fb.points.astype(np.float32)
        # Per axis, in float32: an (na, nb, 2) float64 difference is 64 MB at 2000 keypoints.
        dx = expected[:, None, 0] - b[None, :, 0]
        dy = expected[:, None, 1] - b[None, :, 1]
        mask = (dx * dx + dy * dy <= np.float32(radius_px) ** 2).astype(np.uint8)
    ia, ib = _ratio_matches(fa, fb, DETECTORS[name].norm, options.ratio, mask)
    n = len(ia)
    where = f" within {radius_px:.0f} px of the navigation's prediction" if mask is not None else ""
    if n < need:
        return PairResult(False, f"too few matches ({n}{where}, need {need})", matches=n)
    pa, pb = fa.points[ia], fb.points[ib]
    H, inlier = cv2.findHomography(pa, pb, ROBUST_METHODS[options.robust], options.ransac_threshold,
                                   maxIters=options.ransac_iterations, confidence=0.999)
    if H is None:
        return PairResult(False, "no homography fits the matches", matches=n)
    inlier = inlier.ravel().astype(bool)
    k = int(inlier.sum())
    if k < need:
        return PairResult(False, f"too few inliers ({k} of {n} matches{where}, need {need})", n, k, H=H)
    resid = np.linalg.norm(apply_homography(H[None], pa[inlier])[0] - pb[inlier], axis=1)
    rms = float(np.sqrt(np.mean(resid ** 2)))
    reason, overlap = check_homography(H, camera, options)
    if reason:
        return PairResult(False, reason, n, k, overlap, rms, H)
    # The kept points of b are a's inliers under the fit rather than b's own
    # keypoints: the fit averages every inlier's localisation error (measured:
    # single SIFT keypoints up to 1.7 px off on the ground under true poses,
    # the fit within 0.12 px over the overlap).
    kept_a = pa[inlier][spread_subset(pa[inlier], options.keep_points)]
    return PairResult(True, "", n, k, overlap, rms, H, kept_a, apply_homography(H[None], kept_a)[0], name)


#: Rejections that say the features were too few (rather than a false fit):
#: these pairs are tried by intensity alignment.
_FEATURELESS = ("too few features", "too few matches", "too few inliers", "no homography")


def _raster_to_cv(H):
    """A raster-pixel homography (centres at +0.5) as OpenCV pixels (centres on integers)."""
    T = np.array([[1.0, 0, 0.5], [0, 1, 0.5], [0, 0, 1]])
    Ti = np.array([[1.0, 0, -0.5], [0, 1, -0.5], [0, 0, 1]])
    return Ti @ H @ T


def _cv_to_raster(H):
    T = np.array([[1.0, 0, 0.5], [0, 1, 0.5], [0, 0, 1]])
    Ti = np.array([[1.0, 0, -0.5], [0, 1, -0.5], [0, 0, 1]])
    return T @ H @ Ti


def ecc_image(image: np.ndarray, camera: Camera) -> np.ndarray:
    """A frame as ECC compares it: grey, undistorted to the pinhole camera, locally normalised."""
    grey = to_grey8(image)
    if camera.distortion is not None:
        grey = cv2.undistort(grey, camera.K_opencv, np.array(camera.distortion, dtype=np.float64))
    return local_normalise(grey)


#: Pyramid levels of the ECC refinement (halvings): the coarsest absorbs a
#: prediction some 20 px off, the finest gives the accuracy.
ECC_LEVELS = 3


def register_pair_ecc(ia: np.ndarray, ib: np.ndarray, camera: Camera, predicted_H: np.ndarray,
                      radius_px: float, options: RegistrationOptions | None = None) -> PairResult:
    """Register frame ``a`` to ``b`` by intensity: ECC from the navigation's prediction.

    Parameters
    ----------
    ia, ib : ndarray
        The two frames as :func:`ecc_image` makes them.
    camera : Camera
    predicted_H : ndarray (3, 3)
        The navigation's ``a -> b`` homography, raster pixels (the start).
    radius_px : float
        How far the result may move a point of the overlap from the
        prediction (the navigation's uncertainty), pixels.
    options : RegistrationOptions, optional

    Returns
    -------
    PairResult
        ``method="ecc"``; rejected when ECC does not converge, its
        correlation is below ``options.ecc_min_correlation``, it moves the
        overlap's centre further than ``radius_px`` from the prediction, or it
        fails :func:`check_homography`.
    """
    options = options or RegistrationOptions()
    Hp = np.asarray(predicted_H, dtype=float)
    Hp = Hp / Hp[2, 2]
    corners = image_corners(camera)
    frame = shapely.Polygon(corners)
    inv = np.linalg.inv(Hp)
    back = shapely.Polygon(apply_homography(inv[None], corners)[0])   # b's frame in a's pixels
    shared = shapely.intersection(frame, back) if back.is_valid else shapely.Polygon()
    if shared.is_empty or shared.area < options.ecc_min_overlap * frame.area:
        return PairResult(False, "too little predicted overlap for intensity alignment", method="ecc")
    rows, cols = ia.shape
    yy, xx = np.mgrid[0:rows, 0:cols]
    # OpenCV's mask is the input image's (b): b's pixels predicted inside a, shrunk by the
    # search radius so that the true overlap holds them whatever the navigation's error.
    pa = apply_homography(inv[None], np.column_stack([xx.ravel() + 0.5, yy.ravel() + 0.5]))[0]
    margin = min(radius_px, 0.2 * min(rows, cols))
    inside = ((pa[:, 0] > margin) & (pa[:, 0] < cols - margin) & (pa[:, 1] > margin)
              & (pa[:, 1] < rows - margin)).reshape(rows, cols)
    if inside.sum() < options.ecc_min_overlap * 0.5 * rows * cols:
        return PairResult(False, "too little predicted overlap for intensity alignment", method="ecc")
    W = _raster_to_cv(Hp).astype(np.float32)
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 60, 1e-5)
    rho = float("nan")
    try:
        for level in range(ECC_LEVELS - 1, -1, -1):
            f = 2.0 ** -level
            c = 0.5 * f - 0.5     # cv pixel x of the full frame is (x + 0.5) f - 0.5 at this level
            S = np.array([[f, 0, c], [0, f, c], [0, 0, 1.0]])
            if level:
                ta = cv2.resize(ia, None, fx=f, fy=f, interpolation=cv2.INTER_AREA)
                tb = cv2.resize(ib, None, fx=f, fy=f, interpolation=cv2.INTER_AREA)
                mask = cv2.resize(inside.astype(np.uint8), (ta.shape[1], ta.shape[0]),
                                  interpolation=cv2.INTER_NEAREST)
            else:
                ta, tb, mask = ia, ib, inside.astype(np.uint8)
            Wl = (S @ W @ np.linalg.inv(S)).astype(np.float32)
            rho, Wl = cv2.findTransformECC(ta, tb, Wl, cv2.MOTION_HOMOGRAPHY, criteria, mask, 1 if level else 3)
            W = (np.linalg.inv(S) @ Wl @ S).astype(np.float32)
    except cv2.error:
        return PairResult(False, "intensity alignment did not converge", method="ecc")
    H = _cv_to_raster(W.astype(np.float64))
    H = H / H[2, 2]
    if not np.all(np.isfinite(H)) or not rho >= options.ecc_min_correlation:
        return PairResult(False, f"intensity alignment correlation too low ({rho:.2f}, need "
                                 f"{options.ecc_min_correlation:g})", H=H, method="ecc")
    centre = np.array(shared.centroid.coords[0])[None]
    moved = float(np.linalg.norm(apply_homography(H[None], centre)[0] - apply_homography(Hp[None], centre)[0]))
    if moved > radius_px:
        return PairResult(False, f"intensity alignment far from the navigation ({moved:.0f} px, limit "
                                 f"{radius_px:.0f} px)", H=H, method="ecc")
    reason, overlap = check_homography(H, camera, options)
    if reason:
        return PairResult(False, reason, overlap=overlap, H=H, method="ecc")
    # points: a grid over the overlap under the fit, spread as a feature pair's inliers are
    gy, gx = np.mgrid[0.05:0.96:0.1, 0.05:0.96:0.1]
    grid = np.column_stack([gx.ravel() * cols, gy.ravel() * rows])
    gb = apply_homography(H[None], grid)[0]
    ok = (gb[:, 0] > 0) & (gb[:, 0] < cols) & (gb[:, 1] > 0) & (gb[:, 1] < rows)
    grid = grid[ok]
    if len(grid) < 4:
        return PairResult(False, "too little overlap for intensity alignment", H=H, method="ecc")
    kept = grid[spread_subset(grid, options.keep_points)]
    return PairResult(True, "", 0, 0, overlap, float("nan"), H, kept, apply_homography(H[None], kept)[0], "ecc")


# --- many pairs ----------------------------------------------------------------------------------

class FeatureCache:
    """Features of recently used frames, at most ``capacity``, computed once each.

    Thread-safe: the first thread asking for a frame computes it while the
    others wait on its future, so no frame is computed twice at the same time.
    """

    def __init__(self, compute: Callable[[int], Features], capacity: int):
        self._compute = compute
        self._capacity = int(capacity)
        self._items: OrderedDict = OrderedDict()
        self._lock = threading.Lock()
        self.computed = 0

    def get(self, i: int) -> Features:
        with self._lock:
            future = self._items.get(i)
            owner = future is None
            if owner:
                future = Future()
                self._items[i] = future
                self.computed += 1
                while len(self._items) > self._capacity:
                    self._items.popitem(last=False)
            else:
                self._items.move_to_end(i)
        if owner:
            try:
                future.set_result(self._compute(i))
            except BaseException as exc:
                future.set_exception(exc)
                with self._lock:
                    self._items.pop(i, None)
                raise
        return future.result()


def predicted_homographies(camera: Camera, nav: Navigation, pairs: np.ndarray) -> np.ndarray:
    """The navigation's ``a -> b`` homographies (raster pixels) of ``pairs``, shape (P, 3, 3)."""
    H = frame_homography(camera, nav.x, nav.y, nav.altitude, nav.heading, nav.pitch, nav.roll)
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    return H[pairs[:, 1]] @ np.linalg.inv(H[pairs[:, 0]])


def register_pairs(source, camera: Camera, pairs, predicted: Navigation | None = None, sigma_m=None,
                   options: RegistrationOptions | None = None, threads: int = 1, progress=None):
    """Register frame pairs and keep well-spread inliers of the accepted ones.

    Parameters
    ----------
    source : Navigation or sequence of path-like
        The frames (a navigation's resolved ``paths``, or paths directly);
        ``pairs`` index into it.
    camera : Camera
    pairs : array_like (P, 2) int
    predicted : Navigation, optional
        Poses predicting each pair's homography for the guided search (the
        current navigation or optimised poses). ``None``: unguided.
    sigma_m : float or array_like (P,), optional
        Position uncertainty of each pair's relative pose, metres (default
        ``options.nav_sigma_m``); the search radius is
        ``options.search_sigmas * sigma_m`` over frame ``b``'s ground sampling
        distance. Fold the heading's uncertainty in here (its effect at the
        frame's edge) when it matters.
    options : RegistrationOptions, optional
    threads : int
        Threads (OpenCV releases the GIL in detection, matching and RANSAC).
    progress : callable(fraction, message), optional

    Returns
    -------
    (Matches, RegistrationReport)
        ``Matches`` holds the accepted pairs only (``report.pairs[report.accepted]``),
        each with at most ``options.keep_points`` points; the report covers
        every input pair, in input order.

    Raises
    ------
    ImageError
        A frame is missing or unreadable (an input error, not a rejection).
    OptionError
    """
    # Long: one bounded thread-pool loop over the pairs, with the fallbacks and the
    # report kept in step; the per-pair work is register_pair / register_pair_ecc.
    options = (options or RegistrationOptions()).check()
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    nav = source if isinstance(source, Navigation) else None
    paths = list(nav.paths if nav is not None else source)
    if len(pairs) and (pairs.min() < 0 or pairs.max() >= len(paths)):
        raise OptionError("pairs", f"frame positions must be in [0, {len(paths)})")
    if threads < 1:
        raise OptionError("threads", f"must be at least 1, got {threads!r}")
    P = len(pairs)
    radius = Hp = None
    if predicted is not None:
        if len(predicted) != len(paths):
            raise OptionError("predicted", f"{len(predicted)} poses for {len(paths)} frames")
        Hp = predicted_homographies(camera, predicted, pairs)
        sigma = np.broadcast_to(np.asarray(options.nav_sigma_m if sigma_m is None else sigma_m, float), (P,))
        gsd = ground_sampling_distance(camera, predicted.altitude[pairs[:, 1]])
        radius = options.search_sigmas * sigma / gsd

    local = threading.local()

    def frame(i):
        where = nav.location(i, "image") if nav is not None else None
        return read_frame(paths[i], camera, where)

    def computer(name, contrast):
        def compute(i):
            made = getattr(local, "detectors", None)
            if made is None:
                made = local.detectors = {}
            if name not in made:
                made[name] = DETECTORS[name].create(options.max_features)
            return detect_features(frame(i), camera, options, made[name], name, contrast)
        return compute

    cache = FeatureCache(computer(options.detector, options.contrast), options.cache_frames)
    second = options.fallback_detector
    # The second detector and the intensity copies are made only for the
    # frames of pairs that need them; their caches stay small.
    fallback_cache = FeatureCache(computer(second, options.fallback_contrast), options.cache_frames) if second else None
    ecc_cache = FeatureCache(lambda i: ecc_image(frame(i), camera), min(options.cache_frames, 64))

    def attempt(p, features, name):
        a, b = pairs[p]
        fa, fb = features.get(int(a)), features.get(int(b))
        if Hp is None:
            return register_pair(fa, fb, camera, options, detector_name=name)
        return register_pair(fa, fb, camera, options, Hp[p], float(radius[p]), detector_name=name)

    def one(p):
        result = attempt(p, cache, options.detector)
        if result.accepted:
            return result
        if radius is not None and radius[p] > options.fallback_max_radius_px:
            result.deferred = (second is not None or options.ecc) and result.reason.startswith(_FEATURELESS)
            return result
        if fallback_cache is not None:
            retry = attempt(p, fallback_cache, second)
            if retry.accepted:
                return retry
            # the reason that says the most: the check a fit failed, over "too few"
            if retry.reason.startswith(_FEATURELESS) and not result.reason.startswith(_FEATURELESS):
                retry = result
            result = retry
        if options.ecc and Hp is not None and result.reason.startswith(_FEATURELESS):
            a, b = pairs[p]
            by_ecc = register_pair_ecc(ecc_cache.get(int(a)), ecc_cache.get(int(b)), camera, Hp[p],
                                       float(radius[p]), options)
            if by_ecc.accepted:
                return by_ecc
        return result

    # Pairs sorted by their frames keep the cache hot: consecutive pairs walk
    # the survey, and a crossover's frames recur for its neighbouring pairs.
    order = np.lexsort((pairs.max(1), pairs.min(1)))
    results = [None] * P
    start = time.perf_counter()
    every = max(1, P // 100)

    def record(done, p, result):
        results[p] = result
        if progress is not None and (done % every == 0 or done == P):
            progress(done / P, f"registered {done}/{P} pairs")

    if threads == 1:
        for done, p in enumerate(order, start=1):
            record(done, p, one(p))
    else:
        # A bounded window of pairs in flight keeps the order (and the cache) local.
        with ThreadPoolExecutor(threads) as pool:
            pending = deque()
            done = 0
            for p in order:
                pending.append((p, pool.submit(one, p)))
                if len(pending) >= 4 * threads:
                    q, fut = pending.popleft()
                    done += 1
                    record(done, q, fut.result())
            while pending:
                q, fut = pending.popleft()
                done += 1
                record(done, q, fut.result())
    seconds = time.perf_counter() - start
    return _collect(pairs, results, cache.computed, seconds)


def _collect(pairs, results, computed, seconds):
    P = len(pairs)
    H = np.full((P, 3, 3), np.nan)
    for p, r in enumerate(results):
        if r.H is not None:
            H[p] = r.H
    accepted = np.array([r.accepted for r in results], dtype=bool)
    report = RegistrationReport(
        pairs, accepted, np.array([r.reason for r in results], dtype=object),
        np.array([r.matches for r in results], dtype=np.int64), np.array([r.inliers for r in results], dtype=np.int64),
        np.array([r.overlap for r in results], dtype=float), np.array([r.rms for r in results], dtype=float),
        H, computed, seconds, np.array([r.method if r.accepted else "" for r in results], dtype=object),
        np.array([r.deferred for r in results], dtype=bool))
    kept = [results[p] for p in np.flatnonzero(accepted)]
    counts = np.array([len(r.points_a) for r in kept], dtype=np.int64)
    matches = Matches(pairs[accepted], np.repeat(np.arange(len(kept)), counts),
                      np.concatenate([r.points_a for r in kept]) if kept else np.zeros((0, 2)),
                      np.concatenate([r.points_b for r in kept]) if kept else np.zeros((0, 2)))
    return matches, report


# --- which pairs ---------------------------------------------------------------------------------

def candidate_pairs(footprints, sigma_m=0.0, tried=None, consecutive: bool = True,
                    min_overlap: float = 0.0) -> np.ndarray:
    """Frame pairs the navigation predicts to overlap: consecutive, adjacent lines, crossovers.

    Each footprint is grown by its frame's position uncertainty, so two
    frames are candidates when their footprints come within
    ``sigma_i + sigma_j`` of each other (one STRtree query for all frames).

    Parameters
    ----------
    footprints : Survey or ndarray (N, 4, 2)
        A survey (its ``footprints``) or footprint corners, map metres.
    sigma_m : float or array_like (N,)
        Position uncertainty of each frame, metres.
    tried : array_like (T, 2), optional
        Pairs already registered (either order), left out.
    consecutive : bool
        Always include ``(i, i + 1)``, whatever the footprints say (a wrong
        heading can hide a real overlap).
    min_overlap : float
        Keep only pairs whose grown footprints share at least this fraction
        of the smaller original footprint.

    Returns
    -------
    ndarray (P, 2) int
        ``a < b``, sorted by ``a`` then ``b``.

    Examples
    --------
    >>> sq = lambda x: [[x, 0], [x + 2, 0], [x + 2, 2], [x, 2]]
    >>> fp = np.array([sq(0), sq(1), sq(10), sq(3)], float)
    >>> candidate_pairs(fp).tolist()
    [[0, 1], [1, 2], [1, 3], [2, 3]]
    >>> candidate_pairs(fp, consecutive=False, tried=[[3, 1]]).tolist()
    [[0, 1]]
    """
    fp = footprints.footprints if hasattr(footprints, "footprints") else np.asarray(footprints, dtype=float)
    n = len(fp)
    polys = shapely.polygons(fp)
    sigma = np.broadcast_to(np.asarray(sigma_m, dtype=float), (n,))
    if np.any(~np.isfinite(sigma)) or np.any(sigma < 0):
        raise OptionError("sigma_m", "position uncertainties must be finite and >= 0 metres")
    grown = shapely.buffer(polys, sigma, join_style="mitre") if np.any(sigma > 0) else polys
    i, j = shapely.STRtree(grown).query(grown, predicate="intersects")
    keep = i < j
    i, j = i[keep], j[keep]
    if min_overlap > 0 and len(i):
        shared = shapely.area(shapely.intersection(grown[i], grown[j]))
        area = shapely.area(polys)
        keep = shared >= min_overlap * np.minimum(area[i], area[j])
        i, j = i[keep], j[keep]
    if consecutive and n > 1:
        i = np.concatenate([i, np.arange(n - 1)])
        j = np.concatenate([j, np.arange(1, n)])
    key = np.unique(i.astype(np.int64) * n + j)
    if tried is not None:
        t = np.asarray(tried, dtype=np.int64).reshape(-1, 2)
        done = np.minimum(t[:, 0], t[:, 1]) * n + np.maximum(t[:, 0], t[:, 1])
        key = key[~np.isin(key, done)]
    return np.column_stack([key // n, key % n])
