import numpy as np

from morphable.model.model import build_model
from morphable.model.plausibility import model_plausibility


def population(rng, *, fin: bool, k: int = 12):
    """Gently bumped sheets; with ``fin``, one face in the set has its corner thrown out."""
    # a 16 x 16 lattice 1 mm apart, each cell split along its other diagonal
    xy = np.stack(np.mgrid[0:16, 0:16], axis=-1).reshape(-1, 2).astype(float)
    cell = np.arange(256).reshape(16, 16)[:-1, :-1].ravel()
    triangles = np.concatenate(
        [
            np.column_stack([cell, cell + 1, cell + 16]),
            np.column_stack([cell + 1, cell + 17, cell + 16]),
        ]
    )
    points = np.column_stack([xy, np.zeros(len(xy))])
    shapes = np.repeat(points[None], k, axis=0)
    shapes[:, :, 2] += rng.normal(size=(k, 1)) * 2.0 * np.sin(points[:, 0] / 5.0)
    if fin:
        corner = (points[:, 0] >= 11) & (points[:, 1] < 5)
        shapes[0, corner, 2] += 30.0 * np.where(np.arange(corner.sum()) % 2 == 0, 1.0, -1.0)
    return shapes, triangles


def test_a_clean_model_has_plausible_mean_and_extremes():
    shapes, triangles = population(np.random.default_rng(0), fin=False)
    model = build_model(shapes, None, triangles, tangent=False)
    faces = model_plausibility(model, n_components=3)
    assert list(faces)[:3] == ["mean", "pc1+3sd", "pc1-3sd"]
    assert all(face.plausible for face in faces.values())


def test_one_finned_training_face_taints_the_mean_and_the_extremes():
    shapes, triangles = population(np.random.default_rng(0), fin=True)
    model = build_model(shapes, None, triangles, tangent=False)
    faces = model_plausibility(model, n_components=2)
    assert not faces["mean"].plausible
    # the fin dominates the variance: the first component's +-3 sd faces carry it whole
    assert faces["pc1+3sd"].spikes > faces["mean"].spikes
    assert not faces["pc1+3sd"].plausible and not faces["pc1-3sd"].plausible
