"""Mesh viewer: every mesh under the served folder, with the landmarks found for it.

Routes ``/api/meshes``, ``/api/mesh/data``, ``/api/mesh/texture`` and
``/api/mesh/render`` (:class:`Viewer`). Raw scans, registered faces, the reference,
model previews and synthetic truth alike: a mesh is a file of any format of the
registry :mod:`morphable.io.formats`.

Landmarks of a mesh, the first found of: the mesh file's own; its ``.mesh.csv``; its
``.pts`` mapped through the texture coordinates (a scan's files are in the landmark
folder when one is given); for a registered face or the reference of ``morphable
correspond``, the reference's landmark vertices.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from morphable.geometry import TexturedMesh
from morphable.io.formats import mesh_formats
from morphable.serve import artefacts
from morphable.serve.answers import (
    ApiError,
    Response,
    clean_json,
    mesh_arrays,
    png_data_url,
    request_camera,
    request_field,
    texture_body,
)
from morphable.serve.binary import CONTENT_TYPE, pack_arrays
from morphable.serve.folder import MAX_LISTED, ServedFolder, texture_to_mesh
from morphable.serve.paths import PathRefused
from morphable.serve.scene import render_view

__all__ = ["Viewer"]


class Viewer:
    """The mesh viewer's handlers for one served folder."""

    def __init__(self, folder: ServedFolder):
        self.folder = folder

    def routes(self) -> dict[tuple[str, str], Callable[[dict], Response]]:
        """``(method, route) -> handler``."""
        return {
            ("GET", "/api/meshes"): self.meshes,
            ("GET", "/api/mesh/data"): self.mesh_data,
            ("GET", "/api/mesh/texture"): self.mesh_texture,
            ("POST", "/api/mesh/render"): self.mesh_render,
        }

    def meshes(self, data: dict) -> Response:
        """Every mesh file under the folder: raw scans, registered faces, others."""
        rows = []
        for path in self.folder.walk(mesh_formats()):
            name = self.folder.name(path)
            rows.append({"path": name, "kind": artefacts.mesh_kind(name)})
        return Response.json({"meshes": rows, "truncated": len(rows) >= MAX_LISTED})

    def _mesh_path(self, data: dict) -> Path:
        path = self.folder.path(data)
        suffixes = mesh_formats()
        if path.suffix.lower() not in suffixes:
            kinds = ", ".join(suffixes)
            raise ApiError(400, f"{self.folder.name(path)}: not a mesh file ({kinds})")
        return path

    def _load_mesh(self, path: Path) -> tuple[TexturedMesh, np.ndarray | None, str]:
        from morphable.dataset.discovery import sibling_image
        from morphable.io import read_mesh
        from morphable.io.images import read_image
        from morphable.io.landmarks import read_landmarks
        from morphable.landmarks.run import read_mesh_landmarks

        folder = self.folder

        def load():
            mesh = read_mesh(path)
            texture_path = getattr(mesh, "texture_path", None)
            if texture_path is not None and not Path(texture_path).resolve().is_relative_to(
                folder.root
            ):
                raise PathRefused(f"{folder.name(path)}: texture lies outside the served folder")
            if mesh.texture is None and mesh.uv is not None:
                image = sibling_image(path)
                if image is not None and image.resolve().is_relative_to(folder.root):
                    mesh = replace(mesh.with_texture(read_image(image)), texture_path=image)
            landmarks, source = None, ""
            if mesh.landmarks is not None:
                landmarks, source = mesh.landmarks.points, "mesh file"
            csv_path, pts_path = artefacts.landmark_files_beside(path)
            scan = folder.scan_at(path) if folder.landmarks is not None else None
            if scan is not None:  # a scan's files are in the landmark folder
                files = folder.landmark_files(scan)
                csv_path, pts_path = files["mesh"], files["pts"]
            if landmarks is None and csv_path.is_file():
                landmarks = read_mesh_landmarks(csv_path).points
                source = folder.file_name(csv_path)
            if landmarks is None and pts_path.is_file() and mesh.uv is not None:
                landmarks = texture_to_mesh(mesh, read_landmarks(pts_path).points)
                source = folder.file_name(pts_path)
            if landmarks is None:
                landmarks, source = self._reference_landmarks(path, mesh)
            return mesh, landmarks, source

        return folder.meshes.get(path, load, ("mesh",))

    def _reference_landmarks(self, path: Path, mesh: TexturedMesh) -> tuple:
        """Landmarks of a registered face or the reference: the reference's landmark vertices.

        Every registered face shares the reference's vertex order
        (:func:`~morphable.serve.artefacts.read_reference_landmarks`).
        """
        root = self.folder.root
        corr = artefacts.correspondence_folder(path, root)
        if corr is None:
            return None, ""
        reference = artefacts.reference_record(corr)
        if not reference.is_file() or not reference.resolve().is_relative_to(root):
            return None, ""
        indices = artefacts.read_reference_landmarks(reference)
        if indices is None or indices.max() >= mesh.n_points:
            return None, ""
        return mesh.points[indices], self.folder.name(reference)

    def mesh_data(self, data: dict) -> Response:
        """Any mesh under the folder as typed arrays, with its landmarks (:func:`mesh_arrays`).

        Raw scans, registered faces, the reference, model previews and truth alike; the
        landmarks are found as for :meth:`mesh_render` (``meta.landmarks_source``).
        """
        path = self._mesh_path(data)

        def pack():
            mesh, landmarks, source = self._load_mesh(path)
            arrays, meta = mesh_arrays(mesh, landmarks)
            meta.update(path=self.folder.name(path), landmarks_source=source,
                        colours=mesh.colours is not None)  # fmt: skip
            return pack_arrays(arrays, clean_json(meta))

        body = self.folder.bodies.get(path, pack, ("mesh",))
        return Response(200, CONTENT_TYPE, body, {"Cache-Control": "no-cache"})

    def mesh_texture(self, data: dict) -> Response:
        """The texture image of any mesh under the folder: its PNG or JPEG file as it is, else
        PNG (:func:`~morphable.serve.answers.texture_body`)."""
        path = self._mesh_path(data)
        mesh, _, _ = self._load_mesh(path)
        if mesh.texture is None:
            raise ApiError(404, f"{self.folder.name(path)}: the mesh has no texture image")
        kind, body = self.folder.textures.get(path, lambda: texture_body(mesh), ("mesh",))
        return Response(200, kind, body, {"Cache-Control": "no-cache"})

    def mesh_render(self, data: dict) -> Response:
        """Any mesh under the folder from an orbit camera, as a PNG (the server's renderer)."""
        path = self._mesh_path(data)
        camera = request_camera(data)
        mesh, landmarks, source = self._load_mesh(path)
        show = request_field(data, "landmarks", bool, True) and landmarks is not None
        image = render_view(
            mesh,
            camera,
            wireframe=request_field(data, "wireframe", bool, False),
            textured=request_field(data, "textured", bool, True),
            landmarks=landmarks if show else None,
        )
        return Response.json(
            {
                "image": png_data_url(image),
                "n_points": mesh.n_points,
                "n_triangles": len(mesh.triangles),
                "textured": mesh.texture is not None,
                "colours": mesh.colours is not None,
                "landmarks": 0 if landmarks is None else len(landmarks),
                "landmarks_source": source,
            }
        )
