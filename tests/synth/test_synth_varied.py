"""The varied population: faces outside the procedural and ICT range, truth still known."""

from __future__ import annotations

import ast
import inspect

import numpy as np
import pytest

from morphable.geometry.ops import triangle_normals
from morphable.synth import (
    FacePrior,
    ScannerConfig,
    load_prior,
    procedural_prior,
    synthesise_scan,
    varied_prior,
)
from morphable.synth import priors as priors_module
from morphable.synth.scanner import SOURCE_FACE
from morphable.synth.varied import DEFORMATIONS, face_proportions

SMALL = ScannerConfig(width=320, height=400, focal=650.0)


def _measures(prior, n: int = 40) -> np.ndarray:
    """(n, 2): face width / height (iBUG 0-16 over 27-8) and left-right asymmetry, mm."""
    rng = np.random.default_rng(0)
    lm = prior.topology.landmarks
    rows = []
    for _ in range(n):
        points = prior.shape(prior.sample_identity(rng), np.zeros(len(prior.expression_names)))
        rows.append(face_proportions(points[lm]))
    return np.array(rows)


@pytest.fixture(scope="module")
def varied():
    return load_prior("varied")


def test_a_prior_over_the_procedural_topology(varied):
    assert isinstance(varied, FacePrior) and varied.name == "varied"
    assert varied.topology is procedural_prior().topology
    assert varied.n_identity == procedural_prior().n_identity + len(DEFORMATIONS) + 18
    assert varied.emotions == procedural_prior().emotions
    with pytest.raises(ValueError, match="identity"):
        varied.shape(np.zeros(3), np.zeros(len(varied.expression_names)))


def test_zero_deformation_is_the_base_face(varied):
    rng = np.random.default_rng(1)
    identity = varied.sample_identity(rng)
    k = varied.base.n_identity
    expression = varied.expression("happy", rng)
    base = varied.base.shape(identity[:k], expression)
    coefficients = np.zeros(varied.n_identity - k)
    np.testing.assert_allclose(varied.deform(base, coefficients), base, atol=1e-12)


def test_same_rng_same_face_and_no_folds(varied):
    a = varied.sample_identity(np.random.default_rng(3))
    b = varied.sample_identity(np.random.default_rng(3))
    np.testing.assert_array_equal(a, b)
    topology = varied.topology
    face = topology.face_mask[topology.triangles].all(axis=1)
    rng = np.random.default_rng(4)
    for _ in range(10):
        identity = varied.sample_identity(rng)
        expression = varied.expression("happy", rng)
        base = varied.base.shape(identity[: varied.base.n_identity], expression)
        warped = varied.shape(identity, expression)
        cosine = np.einsum(
            "md,md->m",
            triangle_normals(base, topology.triangles)[face],
            triangle_normals(warped, topology.triangles)[face],
        )
        assert (cosine < 0).mean() < 1e-3  # no triangle turned over


def test_population_lies_outside_the_procedural_range(varied):
    base, other = _measures(procedural_prior()), _measures(varied)
    # asymmetric: most varied faces beyond the most asymmetric procedural face
    assert (other[:, 1] > base[:, 1].max()).mean() > 0.5
    # broader and narrower: a wider spread of width / height, partly outside the range
    assert other[:, 0].std() > 1.5 * base[:, 0].std()
    outside = (other[:, 0] < base[:, 0].min()) | (other[:, 0] > base[:, 0].max())
    assert outside.mean() >= 0.1


def test_varied_over_ict_lies_outside_the_ict_range(ict_model_path):
    ict = load_prior(ict_model_path, n_identity=20)
    over = varied_prior(ict)
    assert over.name == "varied-ict-facekit"
    assert load_prior(f"varied:{ict_model_path}", n_identity=20).name == "varied-ict-facekit"
    base, other = _measures(ict, 30), _measures(over, 30)
    outside = (other[:, 0] < base[:, 0].min()) | (other[:, 0] > base[:, 0].max())
    assert outside.mean() >= 0.3
    assert (other[:, 1] > base[:, 1].max()).mean() > 0.5


def test_hard_scan_of_a_varied_face_keeps_exact_truth(varied):
    result, instance = synthesise_scan(
        varied, seed=0, subject=1, emotion="sad", scanner=SMALL, conditions="hard"
    )
    truth, mesh = result.truth, result.mesh
    np.testing.assert_allclose(truth.landmarks_3d, truth.points[varied.topology.landmarks])
    face = truth.source == SOURCE_FACE
    corners = varied.topology.triangles[truth.triangle[face]]
    surface = np.einsum("pk,pkd->pd", truth.barycentric[face], truth.points[corners])
    distance = np.linalg.norm(mesh.points[face] - surface, axis=1)
    np.testing.assert_allclose(distance, np.abs(truth.noise[face]), atol=1e-9)
    canonical = (truth.points - truth.pose.translation) @ truth.pose.rotation
    np.testing.assert_allclose(canonical, instance.points, atol=1e-9)


def test_priors_module_imports_no_prior_implementation():
    # the import loop of issue 16: priors.py is the floor under procedural, ict, varied
    tree = ast.parse(inspect.getsource(priors_module))
    imported = {
        node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom) and node.module
    }
    for name in ("procedural", "ict", "varied", "registry"):
        assert f"morphable.synth.{name}" not in imported
