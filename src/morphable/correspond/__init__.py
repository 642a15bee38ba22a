"""Dense correspondence: flatten, warp and resample scans onto one reference topology."""

from morphable.correspond.dense import Registration, register_scan
from morphable.correspond.reference import ReferenceGrid, build_reference, face_mask_polygon
from morphable.correspond.warps import WARPS, fit_warp

__all__ = [
    "WARPS",
    "ReferenceGrid",
    "Registration",
    "build_reference",
    "face_mask_polygon",
    "fit_warp",
    "register_scan",
]
