"""Automatic landmarking of scans (thesis 3): detect, extend to 112, map to the mesh, check.

Import the submodules for the full API; the names here are the common entry points. The
stage that landmarks a whole dataset is :func:`morphable.pipeline.landmark.landmark_dataset`.
"""

from morphable.landmarks.detect import DetectionResult, DlibLandmarker, detect_landmarks
from morphable.landmarks.qa import (
    QAEntry,
    ScanLandmarks,
    qa_report,
    read_qa_report,
    write_qa_report,
)
from morphable.landmarks.render import FrontalView, map_to_surface, render_frontal
from morphable.landmarks.run import landmark_mesh
from morphable.landmarks.schemes import SCHEME_112_GROUPS, propose_112
from morphable.landmarks.texture_to_mesh import TextureMapping, texture_to_mesh

__all__ = [
    "SCHEME_112_GROUPS",
    "DetectionResult",
    "DlibLandmarker",
    "FrontalView",
    "QAEntry",
    "ScanLandmarks",
    "TextureMapping",
    "detect_landmarks",
    "landmark_mesh",
    "map_to_surface",
    "propose_112",
    "qa_report",
    "read_qa_report",
    "render_frontal",
    "texture_to_mesh",
    "write_qa_report",
]
