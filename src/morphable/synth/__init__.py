"""Synthetic textured face scans with known ground-truth correspondence.

Priors (:mod:`~morphable.synth.priors`: the built-in :func:`procedural_prior`, or
:func:`ict_prior` from an ICT-FaceKit file) give shapes and albedos; the scanner
(:mod:`~morphable.synth.scanner`) turns one into a BU-4DFE-like raw scan with its ground
truth; :func:`synthesise_dataset` writes a whole dataset (:mod:`~morphable.synth.generate`).
"""

from morphable.synth.albedo import SkinAlbedo, sample_albedo
from morphable.synth.generate import (
    FORMATS,
    subject_id,
    synthesise_dataset,
    synthesise_scan,
    write_truth_landmarks,
)
from morphable.synth.ict import ict_prior
from morphable.synth.priors import (
    EMOTIONS,
    ExpressionTerm,
    FaceInstance,
    FacePrior,
    FaceTopology,
    LinearFacePrior,
    load_prior,
)
from morphable.synth.procedural import procedural_prior
from morphable.synth.scanner import Pose, ScannerConfig, ScanTruth, SyntheticScan, scan

__all__ = [
    "EMOTIONS",
    "FORMATS",
    "ExpressionTerm",
    "FaceInstance",
    "FacePrior",
    "FaceTopology",
    "LinearFacePrior",
    "Pose",
    "ScanTruth",
    "ScannerConfig",
    "SkinAlbedo",
    "SyntheticScan",
    "ict_prior",
    "load_prior",
    "procedural_prior",
    "sample_albedo",
    "scan",
    "subject_id",
    "synthesise_dataset",
    "synthesise_scan",
    "write_truth_landmarks",
]
