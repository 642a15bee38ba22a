"""Dense correspondence: flatten, warp and resample scans onto one reference topology."""

from morphable.correspond.dense import Registration, fit_warp, register_scan
from morphable.correspond.reference import ReferenceGrid, build_reference, face_mask_polygon

__all__ = [
    "ReferenceGrid",
    "Registration",
    "build_reference",
    "face_mask_polygon",
    "fit_warp",
    "register_scan",
]
