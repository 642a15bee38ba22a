"""68-point iBUG landmarks in an image, with dlib (thesis 3.2-3.3).

The thesis landmarks each texture image with "a cutting edge facial landmarker" and
then corrects by hand; here that landmarker is dlib's HOG face detector followed by its
ensemble-of-regression-trees shape predictor (Kazemi & Sullivan 2014) trained on the
iBUG 300-W 68-point annotations (the ``shape_predictor_68_face_landmarks.dat`` model of
the ``face-recognition-models`` package).

Pixel convention
    dlib addresses pixel ``(column c, row r)`` as ``point(c, r)`` and the whole image as
    ``rectangle(0, 0, w - 1, h - 1)``: pixel centres at integers from 0, the
    convention of :mod:`morphable.geometry.conventions`, so a part's ``(x(), y())`` is
    used as it is. The parts are integers (dlib rounds the regression's sub-pixel
    output), a quantisation error of at most half a pixel per coordinate.
    (That is dlib's definition, not something a test can measure: a detector's
    output on a mirrored or padded image moves by more than the half pixel at stake.)

The model (~100 MB) is loaded on first use, once per :class:`DlibLandmarker` (and one
shared default instance per process, :func:`default_landmarker`), never at import.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np

from morphable.geometry.landmarks import Landmarks

__all__ = [
    "NO_FACE",
    "DetectionResult",
    "DlibLandmarker",
    "choose_face",
    "default_landmarker",
    "detect_landmarks",
]

#: ``DetectionResult.reason`` when the detector found no face at any tried scale.
NO_FACE = "no face found"
#: Upsampling levels tried in turn (0: the image as it is; 1: doubled once), the second
#: only when the first finds nothing — small faces need it, large ones are slower with it.
_UPSAMPLE_LEVELS = (0, 1)
#: Images whose longer side exceeds this are shrunk (by an integer factor) before
#: detection: dlib's detector is slow on multi-megapixel images and the predictor gains
#: nothing from more than ~400 px across the face. Landmarks are scaled back.
_MAX_SIDE = 1600
#: SVM-margin threshold of a second pass (both upsampling levels again) when nothing
#: clears dlib's default threshold 0: a scan's texture holds one face, so the most
#: confident candidate is taken even when it is a weak one (its negative ``score`` tells
#: a reviewer, and a wrong face shows up in QA's Procrustes residual). A flat or noise
#: image still gives no candidate at all.
_FALLBACK_THRESHOLD = -0.6


@dataclass(frozen=True)
class DetectionResult:
    """The outcome of running the landmarker on one image.

    Attributes
    ----------
    landmarks : Landmarks or None
        68 iBUG points, ``space="image"``, pixels of the input image (x right, y down,
        centres at integers); None when no face was found.
    score : float
        Detector confidence of the chosen face (dlib's SVM margin; > 0 is a detection at
        the default threshold, a negative one comes from the fallback pass at
        :data:`_FALLBACK_THRESHOLD`); NaN when no face was found.
    box : (left, top, right, bottom) tuple of float or None
        The face rectangle in input pixels (inclusive pixel indices, dlib's convention).
    reason : str
        Empty when a face was found, else why not (:data:`NO_FACE`).
    upsample : int
        The upsampling level at which the face was found (-1 when none).
    n_faces : int
        Faces found at that level; the highest-scoring one is used by
        :meth:`DlibLandmarker.detect` (all by :meth:`DlibLandmarker.detect_all`).
    """

    @property
    def area(self) -> float:
        """The face box's area, pixels^2 (0 when no face)."""
        if self.box is None:
            return 0.0
        left, top, right, bottom = self.box
        return float((right - left + 1) * (bottom - top + 1))

    landmarks: Landmarks | None
    score: float
    box: tuple[float, float, float, float] | None
    reason: str
    upsample: int = -1
    n_faces: int = 0

    @property
    def found(self) -> bool:
        """True when a face (and so 68 landmarks) was found."""
        return self.landmarks is not None


def _default_model_path() -> Path:
    """The 68-point predictor shipped by ``face-recognition-models``.

    Located from the package's import spec without importing it: the package's own
    helper (and its ``__init__``) needs ``pkg_resources``, gone from recent setuptools.
    """
    from importlib.util import find_spec

    spec = find_spec("face_recognition_models")
    if spec is None or not spec.submodule_search_locations:
        raise ModuleNotFoundError(
            "face-recognition-models is not installed: pip install face-recognition-models"
        )
    return Path(next(iter(spec.submodule_search_locations))) / "models" / PREDICTOR_FILE


#: File name of the iBUG 68-point shape predictor inside ``face_recognition_models``.
PREDICTOR_FILE = "shape_predictor_68_face_landmarks.dat"


class DlibLandmarker:
    """A dlib face detector and 68-point shape predictor, loaded on first use.

    Parameters
    ----------
    predictor_path : path-like, optional
        A dlib ``shape_predictor`` model with the 68 iBUG points; default the one of
        ``face-recognition-models``.

    Notes
    -----
    Thread-safe loading; dlib's detector and predictor calls themselves are used from one
    thread at a time per instance (a lock guards them).
    """

    def __init__(self, predictor_path: str | Path | None = None) -> None:
        self._path = None if predictor_path is None else Path(predictor_path)
        self._lock = threading.Lock()
        self._detector = None
        self._predictor = None

    @property
    def predictor_path(self) -> Path:
        """The shape-predictor model file."""
        return self._path if self._path is not None else _default_model_path()

    def _load(self):
        if self._predictor is None:
            import dlib

            path = self.predictor_path
            if not path.is_file():
                raise FileNotFoundError(f"{path}: dlib shape predictor model not found")
            self._detector = dlib.get_frontal_face_detector()
            self._predictor = dlib.shape_predictor(str(path))
        return self._detector, self._predictor

    def detect(self, image: np.ndarray) -> DetectionResult:
        """Find the most confident face and its 68 landmarks.

        Parameters
        ----------
        image : (h, w, 3) uint8 RGB or (h, w) uint8 grey
            Row 0 at the top.

        Returns
        -------
        DetectionResult
            ``found`` False (with ``reason``) when no face is found at the default scale
            nor after upsampling once, at dlib's default threshold nor at
            :data:`_FALLBACK_THRESHOLD`.

        Raises
        ------
        ValueError
            The image is not uint8 (h, w) or (h, w, 3).
        """
        faces = self._detect(image, every=False)
        return faces[0] if faces else DetectionResult(None, float("nan"), None, NO_FACE)

    def detect_all(self, image: np.ndarray) -> tuple[DetectionResult, ...]:
        """Every face and its 68 landmarks, ordered left to right (box centres).

        Parameters
        ----------
        image : (h, w, 3) uint8 RGB or (h, w) uint8 grey

        Returns
        -------
        tuple of DetectionResult
            Empty when no face is found (the same search as :meth:`detect`); each
            result's ``n_faces`` is the number found.
        """
        faces = self._detect(image, every=True)
        return tuple(sorted(faces, key=lambda f: f.box[0] + f.box[2]))

    def _detect(self, image: np.ndarray, *, every: bool) -> list[DetectionResult]:
        image = np.asarray(image)
        if (
            image.dtype != np.uint8
            or image.ndim not in (2, 3)
            or (image.ndim == 3 and image.shape[2] != 3)
        ):
            raise ValueError(
                f"image must be (h, w, 3) or (h, w) uint8, got {image.shape} {image.dtype}"
            )
        factor = int(np.ceil(max(image.shape[:2]) / _MAX_SIDE))
        small = image[::factor, ::factor] if factor > 1 else image
        small = np.ascontiguousarray(small)
        with self._lock:
            detector, predictor = self._load()
            import dlib

            for threshold in (0.0, _FALLBACK_THRESHOLD):
                for level in _UPSAMPLE_LEVELS:
                    boxes, scores, _ = detector.run(small, level, threshold)
                    if len(boxes):
                        break
                if len(boxes):
                    break
            else:
                return []
            chosen = range(len(boxes)) if every else [int(np.argmax(scores))]
            found = []
            for k in chosen:
                rect = boxes[k]
                shape = predictor(
                    small, dlib.rectangle(rect.left(), rect.top(), rect.right(), rect.bottom())
                )
                found.append((k, np.array([[p.x, p.y] for p in shape.parts()], np.float64)))
        results = []
        for k, parts in found:
            if len(parts) != 68:
                raise ValueError(
                    f"{self.predictor_path}: model gives {len(parts)} points, not 68"
                )
            rect = boxes[k]
            # Pixel centre k of the subsampled image is centre k * factor of the input.
            box = tuple(
                float(v) * factor for v in (rect.left(), rect.top(), rect.right(), rect.bottom())
            )
            results.append(
                DetectionResult(
                    Landmarks(parts * factor), float(scores[k]), box, "", level, len(boxes)
                )
            )
        return results

    def face_score(self, image: np.ndarray, *, upsample: int = 1) -> float:
        """The SVM margin of the most face-like window in ``image`` (no landmarks).

        A quick test of whether an image shows an upright face, for choosing among
        rotated renders (:mod:`morphable.landmarks.orientation`): one detector pass at
        ``upsample`` and :data:`_FALLBACK_THRESHOLD`.

        Parameters
        ----------
        image : (h, w, 3) or (h, w) uint8
        upsample : int, keyword-only
            Upsampling level of the pass.

        Returns
        -------
        float
            The best window's margin (> 0: a detection at dlib's default threshold);
            ``-inf`` when no window clears :data:`_FALLBACK_THRESHOLD`.
        """
        image = np.ascontiguousarray(image)
        if image.dtype != np.uint8 or image.ndim not in (2, 3):
            raise ValueError(f"image must be (h, w, 3) or (h, w) uint8, got {image.shape}")
        with self._lock:
            detector, _ = self._load()
            _, scores, _ = detector.run(image, upsample, _FALLBACK_THRESHOLD)
        return float(max(scores)) if len(scores) else -np.inf


def choose_face(
    faces: tuple[DetectionResult, ...], face: int | None = None
) -> tuple[DetectionResult, str]:
    """Pick one of several detected faces: face ``face`` (1-based, left to right) or the
    largest, with a note for the user when there was a choice.

    Parameters
    ----------
    faces : tuple of DetectionResult
        From :meth:`DlibLandmarker.detect_all` (left to right).
    face : int, optional
        1-based index; default the face with the largest box.

    Returns
    -------
    (DetectionResult, str)
        The face and a note (empty when there was one face and none was asked for).

    Raises
    ------
    ValueError
        No face, or ``face`` out of range.

    Examples
    --------
    >>> small = DetectionResult(None, 1.0, (0, 0, 9, 9), "")
    >>> big = DetectionResult(None, 0.5, (50, 0, 89, 39), "")
    >>> chosen, note = choose_face((small, big))
    >>> chosen is big, note
    (True, '2 faces found; fitting face 2 (the largest, left to right); --face N picks another')
    """
    if not faces:
        raise ValueError(NO_FACE)
    if face is not None:
        if not 1 <= face <= len(faces):
            raise ValueError(f"--face {face}: {len(faces)} face(s) found (1 to {len(faces)})")
        note = f"{len(faces)} faces found; fitting face {face}" if len(faces) > 1 else ""
        return faces[face - 1], note
    index = max(range(len(faces)), key=lambda k: faces[k].area)
    note = (
        f"{len(faces)} faces found; fitting face {index + 1} (the largest, left to right);"
        " --face N picks another"
        if len(faces) > 1
        else ""
    )
    return faces[index], note


@cache
def default_landmarker() -> DlibLandmarker:
    """The process-wide landmarker with the default model (loaded on first detect)."""
    return DlibLandmarker()


def detect_landmarks(image: np.ndarray, *, landmarker: DlibLandmarker | None = None):
    """68 iBUG landmarks of the most confident face in ``image``.

    Parameters
    ----------
    image : (h, w, 3) or (h, w) uint8
    landmarker : DlibLandmarker, keyword-only, optional
        Default :func:`default_landmarker`.

    Returns
    -------
    DetectionResult
    """
    return (landmarker or default_landmarker()).detect(image)
