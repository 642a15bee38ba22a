import numpy as np
import pytest

from morphable.geometry import Landmarks, TexturedMesh


def _square(**kwargs):
    return TexturedMesh(
        points=[[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]],
        triangles=[[0, 1, 2], [0, 2, 3]],
        **kwargs,
    )


def test_arrays_are_read_only_and_caller_arrays_untouched():
    points = np.zeros((3, 3))
    mesh = TexturedMesh(points, [[0, 1, 2]])
    assert points.flags.writeable
    with pytest.raises(ValueError):
        mesh.points[0, 0] = 1.0
    with pytest.raises(AttributeError):
        mesh.points = points  # frozen dataclass


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"points": np.zeros((3, 2)), "triangles": [[0, 1, 2]]}, "points must have shape"),
        ({"points": [[0, 0, np.nan]] * 3, "triangles": [[0, 1, 2]]}, "NaN"),
        ({"points": np.zeros((3, 3)), "triangles": [[0, 1, 3]]}, "index 3 out of range"),
        ({"points": np.zeros((3, 3)), "triangles": [[0, 1, -1]]}, "index -1 out of range"),
        ({"points": np.zeros((3, 3)), "triangles": [[0.0, 1.0, 2.0]]}, "integers"),
        (
            {"points": np.zeros((3, 3)), "triangles": [[0, 1, 2]], "uv": np.zeros((2, 2))},
            "per-vertex uv",
        ),
        (
            {
                "points": np.zeros((3, 3)),
                "triangles": [[0, 1, 2]],
                "uv": np.zeros((2, 2)),
                "triangles_uv": [[0, 1, 2]],
            },
            "out of range",
        ),
        (
            {"points": np.zeros((3, 3)), "triangles": [[0, 1, 2]], "texture": np.zeros((2, 2, 3))},
            "uint8",
        ),
    ],
)
def test_validation_names_the_problem(kwargs, message):
    with pytest.raises(ValueError, match=message):
        TexturedMesh(**kwargs)


def test_per_corner_uv_keeps_seams():
    uv = [[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5]]
    mesh = _square(uv=uv, triangles_uv=[[0, 1, 2], [4, 2, 3]])  # vertex 0 on a seam
    assert not mesh.has_per_vertex_uv
    assert mesh.per_vertex_uv() is None
    np.testing.assert_array_equal(mesh.corner_uv[1, 0], [0.5, 0.5])
    seamless = _square(uv=uv[:4])
    assert seamless.has_per_vertex_uv
    np.testing.assert_array_equal(seamless.per_vertex_uv(), uv[:4])


def test_with_points_shares_topology_and_moves_vertex_landmarks():
    landmarks = Landmarks([[1, 1, 0]], space="mesh", vertex_indices=[2])
    mesh = _square(uv=[[0, 0], [1, 0], [1, 1], [0, 1]], landmarks=landmarks)
    moved = mesh.with_points(mesh.points + [0, 0, 5])
    assert moved.triangles is mesh.triangles
    assert moved.uv is mesh.uv
    np.testing.assert_array_equal(moved.landmarks.points, [[1, 1, 5]])
    np.testing.assert_array_equal(mesh.points[:, 2], 0)


def test_transformed_moves_free_landmarks():
    class Shift:
        def apply(self, points):
            return np.asarray(points) + [10, 0, 0]

    mesh = _square(landmarks=Landmarks([[0.5, 0.5, 0]], space="mesh"))
    out = mesh.transformed(Shift())
    np.testing.assert_array_equal(out.landmarks.points, [[10.5, 0.5, 0]])
    np.testing.assert_array_equal(out.points[:, 0], [10, 11, 11, 10])


def test_normals_and_area():
    mesh = _square()
    np.testing.assert_allclose(mesh.vertex_normals, [[0, 0, 1]] * 4)
    np.testing.assert_allclose(mesh.triangle_normals, [[0, 0, 1]] * 2)
    assert mesh.surface_area == pytest.approx(1.0)


def test_image_landmarks_rejected_on_mesh():
    with pytest.raises(ValueError, match="space='mesh'"):
        _square(landmarks=Landmarks(np.zeros((3, 2))))
