"""Rigid/similarity alignment of landmark sets: Procrustes and GPA (thesis chapter 4)."""

from morphable.alignment.gpa import GPAResult, face_frame_rotation, gpa, post_align, rescale
from morphable.alignment.procrustes import ProcrustesResult, optimal_rotation, procrustes

__all__ = [
    "GPAResult",
    "ProcrustesResult",
    "face_frame_rotation",
    "gpa",
    "optimal_rotation",
    "post_align",
    "procrustes",
    "rescale",
]
