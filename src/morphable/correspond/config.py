"""The correspondence stage's options, validated when built (:class:`CorrespondConfig`).

It composes the configs of the algorithms the stage runs (:class:`NICPConfig`,
:class:`FlowConfig`, :class:`LandmarkPriorConfig`), so their tuning reaches the stage from
the Python API and from a config file (``[correspond]``, ``[correspond.nicp]``,
``[correspond.flow]``, ``[correspond.landmark_prior]``). Every field is a plain value or
one of these frozen dataclasses.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from morphable.correspond.landmark_prior import LandmarkPriorConfig
from morphable.correspond.nicp import NICPConfig
from morphable.correspond.texture_flow import FlowConfig
from morphable.correspond.warps import WARPS, Warp
from morphable.landmarks.texture_to_mesh import SNAP_TOLERANCE_MM, SNAP_TOLERANCE_PX

__all__ = ["CONTOURS", "FILLS", "REFINES", "CorrespondConfig"]

#: How unobserved vertices can be filled (:attr:`CorrespondConfig.fill`)
FILLS = ("predict", "template", "harmonic")
#: The refinements (:attr:`CorrespondConfig.refine`); ``"nicp"`` runs the stage's
#: refinement steps (non-rigid ICP, then the subject flow and the landmark prior)
REFINES = ("none", "nicp")
#: How the jaw-contour points of 2D landmarks are taken (:attr:`CorrespondConfig.contour`)
CONTOURS = ("march", "slide", "fixed")


@dataclass(frozen=True)
class CorrespondConfig:
    """Options of the correspondence stage.

    Attributes
    ----------
    warp : str
        A name of :data:`~morphable.correspond.warps.WARPS` (``"tps"``, ``"pwa"``).
    grid_step : float
        Reference grid spacing, mm.
    texture_width : int
        Width of each registered texture in the reference layout, pixels.
    mask_margin : float
        Grow the face mask by this many mm beyond the perimeter landmarks.
    landmarks_dir : Path or None
        Folder holding ``<scan id><landmark_suffix>`` files; None: beside each scan.
    landmark_suffix : str
        ``.pts`` (the landmark stage's output) or e.g. ``.gt.pts`` for synthetic truth.
    snap_tolerance_px, snap_tolerance_mm : float
        A 2D texture landmark on no textured triangle but within this many texture
        pixels of one, and this many mm measured on its surface, is snapped onto it;
        farther off it is missing (:func:`~morphable.correspond.inputs.scan_landmarks`,
        :func:`~morphable.landmarks.texture_to_mesh.texture_to_mesh`).
    lift_along_rays : bool
        A 2D texture landmark that is off the surface (the rim of an eye hole, the lip
        gap, the underside of a jaw the scanner missed) is placed on its pixel's ray,
        through the texture's own camera
        (:func:`~morphable.landmarks.texture_camera.fit_texture_camera`), at the point
        nearest to where the aligned batch's mean puts it; missing as before when the
        texture is no single camera's view (an atlas), for the cheek contour (which
        ``contour`` places), and when the ray passes farther than
        :data:`~morphable.correspond.inputs.LIFT_MAX_MM` from that point. False: every
        point off the surface is missing.
    fill : {"predict", "template", "harmonic"}
        How unobserved vertices (:func:`~morphable.correspond.dense.observed_vertices`)
        get their position and colour: predicted from the observed part of the same face
        by the other registrations' statistics
        (:mod:`morphable.correspond.completion`; with too few registrations, the
        template fill), from the mean registered face
        (:func:`~morphable.correspond.dense.fill_from_template`), or by a harmonic
        membrane from the surrounding data. Each scan's JSON records the method.
    outlier_z : float or None
        Landmarks whose aligned distance from the mean exceeds the landmark's median by
        this many robust standard deviations are treated as missing
        (:func:`~morphable.correspond.checks.landmark_outliers`); None keeps every
        landmark on the surface. Only landmarks from 2D images: a 3D landmark file's
        points are taken as given.
    refine : {"none", "nicp"}
        Refine every registration by optimal-step non-rigid ICP onto its raw scan
        (:mod:`morphable.correspond.nicp`; the reference-layout texture stays the TPS
        one, the per-vertex colours are resampled).
    subject_flow : bool
        With ``refine="nicp"``: then move each subject's registrations onto the same
        skin by optical flow between their textures
        (:mod:`morphable.correspond.texture_flow`). Subjects with one scan, and scans
        without a texture or vertex colours, are left as NICP put them.
    landmark_prior : LandmarkPriorConfig or None
        With ``refine="nicp"``: last, pull every registration along its surface towards
        the shape the other subjects' registrations predict from its landmarks
        (:mod:`morphable.correspond.landmark_prior`); None skips it. A subject with too
        few scans of other subjects (``min_training``) is left alone.
    contour : {"march", "slide", "fixed"}
        Landmarks from 2D images (texture clicks or detections, not 3D files): their cheek
        contour points (:data:`~morphable.correspond.inputs.CONTOUR_SEMILANDMARKS`) lie on
        the outline the image shows, which moves around the face as the head turns.
        ``"march"`` (the default) first re-places each where its scan's surface,
        followed outward at the point's height in the aligned frame, turns 75 degrees
        from the front (:func:`~morphable.correspond.contour.march_contour`; missing where
        the scan does not reach that far), aligns again, then lets them slide: a contour
        that does not depend on the photograph's view and lies where 3D landmark files
        put the jaw (docs/landmark-input.md). ``"slide"`` only lets each slide
        around the face (along u of the flattened space, at its height) to where the warp
        bends least (:func:`~morphable.transforms.semilandmarks.slide_semilandmarks`);
        ``"fixed"`` takes them where they were clicked. 3D landmark files are never
        moved.
    landmark_smoothing : float
        Landmarks from 2D images: the thin-plate spline approximates them with this
        ``lambda`` (its normalised frame) instead of interpolating every click; 0
        interpolates. 3D landmark files, and warps that cannot smooth, use 0.
    contour_smoothing : float
        Landmarks from 2D images: the ``lambda`` of their cheek contour points, which
        are the outline the image shows rather than fixed points of the face (tens of mm
        from where a 3D file puts them on a turned head), so the warp follows them far
        more loosely than the inner points (an approximating spline with per-landmark
        uncertainty, :meth:`~morphable.transforms.tps.ThinPlateSpline.fit`).
    nicp : NICPConfig
        The non-rigid ICP of ``refine="nicp"`` (:class:`~morphable.correspond.nicp.NICPConfig`).
    flow : FlowConfig
        The subject flow's optical flow
        (:class:`~morphable.correspond.texture_flow.FlowConfig`).

    Raises
    ------
    ValueError
        At construction, naming the option: an unknown ``warp``, ``fill``, ``refine`` or
        ``contour``, a negative ``landmark_smoothing`` or ``contour_smoothing``,
        a non-positive ``grid_step``, ``texture_width`` or ``outlier_z``, a negative snap
        tolerance, an empty ``landmark_suffix``, or an algorithm config of the wrong type.
    """

    warp: Warp = "tps"
    grid_step: float = 1.0
    texture_width: int = 512
    mask_margin: float = 0.0
    landmarks_dir: Path | None = None
    landmark_suffix: str = ".pts"
    snap_tolerance_px: float = SNAP_TOLERANCE_PX
    snap_tolerance_mm: float = SNAP_TOLERANCE_MM
    lift_along_rays: bool = True
    fill: Literal["predict", "template", "harmonic"] = "predict"
    outlier_z: float | None = 3.5
    refine: Literal["none", "nicp"] = "none"
    subject_flow: bool = True
    landmark_prior: LandmarkPriorConfig | None = LandmarkPriorConfig()
    contour: Literal["march", "slide", "fixed"] = "march"
    landmark_smoothing: float = 1.0
    contour_smoothing: float = 100.0
    nicp: NICPConfig = NICPConfig()
    flow: FlowConfig = FlowConfig()

    def __post_init__(self) -> None:
        def bad(name: str, problem: str) -> ValueError:
            return ValueError(f"CorrespondConfig: {name} {problem}, got {getattr(self, name)!r}")

        if self.warp not in WARPS:
            raise bad("warp", "must be one of " + ", ".join(WARPS))
        if self.fill not in FILLS:
            raise bad("fill", "must be one of " + ", ".join(FILLS))
        if self.refine not in REFINES:
            raise bad("refine", "must be one of " + ", ".join(REFINES))
        if self.contour not in CONTOURS:
            raise bad("contour", "must be one of " + ", ".join(CONTOURS))
        for name in ("landmark_smoothing", "contour_smoothing"):
            if not (_finite(getattr(self, name)) and getattr(self, name) >= 0):
                raise bad(name, "must be a non-negative number")
        if not _positive(self.grid_step):
            raise bad("grid_step", "must be a positive number of mm")
        if isinstance(self.texture_width, bool) or not isinstance(
            self.texture_width, numbers.Integral
        ):
            raise bad("texture_width", "must be a whole number of pixels")
        if self.texture_width < 1:
            raise bad("texture_width", "must be positive")
        if not _finite(self.mask_margin):
            raise bad("mask_margin", "must be a finite number of mm")
        for name in ("snap_tolerance_px", "snap_tolerance_mm"):
            value = getattr(self, name)
            if not (_finite(value) and value >= 0):
                raise bad(name, "must be a non-negative number")
        if self.outlier_z is not None and not _positive(self.outlier_z):
            raise bad("outlier_z", "must be positive or None")
        if not isinstance(self.landmark_suffix, str) or not self.landmark_suffix:
            raise bad("landmark_suffix", "must be a non-empty file name ending")
        if self.landmarks_dir is not None and not isinstance(self.landmarks_dir, (str, Path)):
            raise bad("landmarks_dir", "must be a folder or None")
        for name in ("subject_flow", "lift_along_rays"):
            if not isinstance(getattr(self, name), bool):
                raise bad(name, "must be true or false")
        for name, kind in (("nicp", NICPConfig), ("flow", FlowConfig)):
            if not isinstance(getattr(self, name), kind):
                raise bad(name, f"must be a {kind.__name__}")
        if self.landmark_prior is not None and not isinstance(
            self.landmark_prior, LandmarkPriorConfig
        ):
            raise bad("landmark_prior", "must be a LandmarkPriorConfig or None")


def _finite(value) -> bool:
    """A real number (not a bool) that is finite."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


def _positive(value) -> bool:
    return _finite(value) and value > 0
