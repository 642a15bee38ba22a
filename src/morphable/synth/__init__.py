"""Synthetic textured face scans with known ground-truth correspondence.

Priors (:mod:`~morphable.synth.priors`: the built-in :func:`procedural_prior`,
:func:`ict_prior` from an ICT-FaceKit file, and :func:`varied_prior`, smooth random
deformations of either; :func:`load_prior` by name) give shapes and albedos; the scanner
(:mod:`~morphable.synth.scanner`) turns one into a BU-4DFE-like raw scan with its ground
truth, with the hard conditions of :mod:`~morphable.synth.conditions` if asked;
:func:`synthesise_dataset` writes a whole dataset (:mod:`~morphable.synth.generate`).
"""

from morphable.synth.albedo import SkinAlbedo, sample_albedo
from morphable.synth.conditions import PRESETS, ScanConditions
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
)
from morphable.synth.procedural import procedural_prior
from morphable.synth.registry import load_prior
from morphable.synth.scanner import Pose, ScannerConfig, ScanTruth, SyntheticScan, scan
from morphable.synth.varied import VariedFacePrior, varied_prior

__all__ = [
    "EMOTIONS",
    "FORMATS",
    "ExpressionTerm",
    "FaceInstance",
    "FacePrior",
    "FaceTopology",
    "LinearFacePrior",
    "PRESETS",
    "Pose",
    "ScanConditions",
    "ScanTruth",
    "ScannerConfig",
    "SkinAlbedo",
    "SyntheticScan",
    "VariedFacePrior",
    "ict_prior",
    "load_prior",
    "procedural_prior",
    "sample_albedo",
    "scan",
    "subject_id",
    "synthesise_dataset",
    "synthesise_scan",
    "varied_prior",
    "write_truth_landmarks",
]
