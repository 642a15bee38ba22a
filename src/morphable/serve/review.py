"""Landmark review: the scans in QA order, one scan's landmarks, and saving corrections.

Routes ``/api/scans``, ``/api/scan``, ``/api/scan/texture``, ``/api/scan/mesh``,
``/api/scan/render`` and ``/api/scan/save`` (:class:`Review`).

Landmark files
    Without a landmark folder a scan's landmark files lie beside it (``<scan>.pts``,
    where ``morphable landmark SCANS/`` writes them) and the QA report is
    ``<served folder>/landmarks_qa.csv`` or, serving a folder above the landmarked one,
    the ``landmarks_qa.csv`` of the folders between it and the scans (each report's ids
    relative to its folder). With one, ``DIR/<scan id>.pts`` etc. and
    ``DIR/landmarks_qa.csv``: the names ``morphable landmark PATH --out DIR`` writes and
    reads back (:func:`morphable.landmarks.run.landmark_paths`), for the scan ids of the
    served folder — so serve the folder that was landmarked.

Writes
    Only :meth:`Review.save_landmarks` writes, and only landmark files of a scan of the
    dataset, where they are read from (above): ``<scan>.pts`` (iBUG, 1-based texture
    pixels, :func:`morphable.io.landmarks.write_landmarks`), the hand-correction marker
    ``<scan>.pts.manual`` (:data:`morphable.landmarks.run.MANUAL_SUFFIX`; ``morphable
    landmark`` then never overwrites the ``.pts``) and ``<scan>.mesh.csv`` re-derived from
    the corrected points (as ``morphable landmark`` would), each atomically
    (:mod:`morphable.io.atomic`).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from morphable.errors import MorphableError
from morphable.geometry import Landmarks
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
from morphable.serve.folder import ServedFolder, texture_to_mesh
from morphable.serve.paths import LANDMARKS_LABEL, PathRefused, relative_name, resolve_under
from morphable.serve.scene import GROUP_COLOURS, point_groups, render_view

__all__ = ["Review"]


def _points(data: dict, key: str = "points") -> np.ndarray:
    raw = request_field(data, key, list)
    try:
        points = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError):
        raise ApiError(400, f"{key} must be a list of [x, y] numbers") from None
    if points.ndim != 2 or points.shape[1] != 2 or not len(points):
        raise ApiError(400, f"{key} must be a list of [x, y] pairs, got shape {points.shape}")
    if not np.isfinite(points).all():
        raise ApiError(400, f"{key} must be finite numbers")
    return points


class Review:
    """The landmark review's handlers for one served folder."""

    def __init__(self, folder: ServedFolder):
        self.folder = folder

    def routes(self) -> dict[tuple[str, str], Callable[[dict], Response]]:
        """``(method, route) -> handler``."""
        return {
            ("GET", "/api/scans"): self.scans,
            ("GET", "/api/scan"): self.scan,
            ("GET", "/api/scan/texture"): self.scan_texture,
            ("GET", "/api/scan/mesh"): self.scan_mesh,
            ("POST", "/api/scan/render"): self.scan_render,
            ("POST", "/api/scan/save"): self.save_landmarks,
        }

    def _qa(self, dataset) -> tuple[list[dict], str]:
        """QA entries worst first: ``landmarks_qa.csv`` if present, else computed."""
        folder = self.folder
        qa_file, refused = artefacts.qa_report_path(folder.root), False
        if folder.landmarks is not None:
            qa_file = artefacts.qa_report_path(folder.landmarks)
            try:
                resolve_under(folder.landmarks, qa_file.name, must_exist=False)
            except PathRefused:
                refused = True
        qa_name = folder.file_name(qa_file)
        if refused:
            note = f"{qa_name} leads outside the landmark folder (not read); ranked from .pts"
        elif qa_file.is_file():
            try:
                return artefacts.read_qa_order(qa_file), qa_name
            except ValueError as error:
                note = f"{qa_name} unreadable ({error}); ranked from the .pts files instead"
        elif folder.landmarks is None:
            entries, source = self._reports_below(dataset)
            if entries is not None:
                return entries, source
            note = source or f"no {qa_file.name} (run `morphable landmark`)"
            note += "; ranked from the .pts files"
        else:
            note = (
                f"no {qa_name} (run `morphable landmark PATH --out DIR`); ranked from the "
                ".pts files"
            )
        from morphable.io.landmarks import read_landmarks
        from morphable.landmarks.qa import ScanLandmarks, qa_report

        results = []
        for scan in dataset:
            pts = folder.landmark_files(scan)["pts"]
            if not pts.is_file():
                results.append(ScanLandmarks(scan.id, error="no landmark file"))
                continue
            try:
                lm = read_landmarks(pts)
            except MorphableError as error:
                results.append(ScanLandmarks(scan.id, error=folder.relative(str(error))))
                continue
            results.append(ScanLandmarks(scan.id, texture_landmarks=lm, source="texture"))
        entries = [
            {"id": e.scan_id, "flagged": e.flagged, "reasons": list(e.reasons)}
            for e in qa_report(results)
        ]
        return entries, note

    def _reports_below(self, dataset) -> tuple[list[dict] | None, str]:
        """QA entries of the reports in the folders between the served folder and its scans.

        Serving a folder above the landmarked one (``morphable landmark ROOT/scans``
        wrote ``ROOT/scans/landmarks_qa.csv``, with ids relative to ``scans``): each
        report's ids are taken relative to its folder. A scan listed by two reports is
        ranked by the one nearer the served folder (the larger batch). With several
        reports, the flagged scans of all of them come first, each report's order kept.

        Returns
        -------
        entries : list of dict or None
            None when no such report is readable.
        source : str
            The reports read, and those that could not be; empty when there are none.
        """
        folder = self.folder
        parents = {
            p for scan in dataset for p in scan.path.parents if p.is_relative_to(folder.root)
        }
        parents.discard(folder.root)
        entries, seen, names, problems = [], set(), [], []
        for parent in sorted(parents, key=lambda p: (len(p.parts), p)):
            report = artefacts.qa_report_path(parent)
            if not report.is_file():
                continue
            name = folder.name(report)
            try:
                resolve_under(folder.root, name)  # a link leading out is not read
                rows = artefacts.read_qa_order(report)
            except PathRefused:
                problems.append(f"{name} leads outside the served folder (not read)")
                continue
            except ValueError as error:
                problems.append(folder.relative(f"{name} unreadable ({error})"))
                continue
            prefix = relative_name(folder.root, parent)
            for row in rows:
                scan_id = f"{prefix}/{row['id']}"
                if scan_id not in seen:
                    seen.add(scan_id)
                    entries.append({**row, "id": scan_id})
            names.append(name)
        if not names:
            return None, "; ".join(problems)
        if len(names) > 1:
            entries = [e for e in entries if e["flagged"]] + [
                e for e in entries if not e["flagged"]
            ]
        return entries, "; ".join([", ".join(names), *problems])

    def scans(self, data: dict) -> Response:
        """The dataset's scans, QA-flagged first (the QA report's order)."""
        from morphable.landmarks.run import is_manual

        folder = self.folder
        dataset = folder.find_dataset(refresh=True)
        entries, source = self._qa(dataset)
        known = {scan.id: scan for scan in dataset}
        order = [e for e in entries if e["id"] in known]
        listed = {e["id"] for e in order}
        order += [
            {"id": s.id, "flagged": False, "reasons": []} for s in dataset if s.id not in listed
        ]
        rows = []
        for entry in order:
            scan = known[entry["id"]]
            files = folder.landmark_files(scan)
            rows.append(
                {
                    **entry,
                    "subject": scan.subject,
                    "emotion": scan.emotion,
                    "has_pts": files["pts"].is_file(),
                    "manual": is_manual(files["pts"]),
                }
            )
        if folder.landmarks is not None and rows and not any(row["has_pts"] for row in rows):
            source += (
                f"; no {LANDMARKS_LABEL}/<scan id>.pts for any scan: serve the folder "
                "given to `morphable landmark ... --out DIR`"
            )
        return Response.json({"scans": rows, "qa_source": source, "layout": dataset.layout})

    def scan(self, data: dict) -> Response:
        """One scan for review: texture size, landmarks (texture pixels), groups, QA."""
        from morphable.io.landmarks import read_landmarks
        from morphable.landmarks.run import is_manual
        from morphable.landmarks.schemes import landmark_names

        folder = self.folder
        scan = folder.scan(data)
        mesh = folder.load_scan_mesh(scan)
        if mesh.texture is None:
            raise ApiError(422, f"{folder.name(scan.path)}: the scan has no texture image")
        h, w = mesh.texture.shape[:2]
        files = folder.landmark_files(scan)
        points, problem = None, ""
        if files["pts"].is_file():
            try:
                lm = read_landmarks(files["pts"])
                if lm.space != "image":
                    raise MorphableError(f"{files['pts']}: not 2D texture landmarks")
                points = lm.points
            except MorphableError as error:
                problem = folder.relative(str(error))
        else:
            problem = (
                f"{folder.file_name(files['pts'])}: no landmark file yet (run "
                f"`morphable landmark{'' if folder.landmarks is None else ' --out DIR'}`)"
            )
        n = 0 if points is None else len(points)
        groups = point_groups(n)
        names = list(landmark_names(n)) if n in (68, 112) else [f"p{i}" for i in range(n)]
        return Response.json(
            {
                "id": scan.id,
                "mesh": folder.name(scan.path),
                "width": w,
                "height": h,
                "points": points,
                "groups": groups,
                "names": names,
                "colours": {
                    g: list(GROUP_COLOURS.get(g.removesuffix("_extra"), (250,) * 3))
                    for g in set(groups)
                },
                "pts": folder.file_name(files["pts"]),
                "manual": is_manual(files["pts"]),
                "problem": problem,
                "has_uv": mesh.uv is not None,
            }
        )

    def scan_texture(self, data: dict) -> Response:
        """The scan's texture image (its pixels are the ``.pts`` coordinates): its PNG or JPEG
        file as it is, else PNG (:func:`~morphable.serve.answers.texture_body`)."""
        folder = self.folder
        scan = folder.scan(data)
        mesh = folder.load_scan_mesh(scan)
        if mesh.texture is None:
            raise ApiError(422, f"{folder.name(scan.path)}: the scan has no texture image")
        kind, body = folder.textures.get(scan.path.resolve(), lambda: texture_body(mesh))
        return Response(200, kind, body, {"Cache-Control": "no-cache"})

    def scan_mesh(self, data: dict) -> Response:
        """The scan's mesh as typed arrays (:func:`mesh_arrays`), for the review's 3D view.

        No landmarks: the page maps its current texture points through the texture
        coordinates itself, and picks on the surface back into texture pixels.
        """
        folder = self.folder
        scan = folder.scan(data)
        mesh = folder.load_scan_mesh(scan)

        def pack():
            arrays, meta = mesh_arrays(mesh)
            meta["path"] = folder.name(scan.path)
            return pack_arrays(arrays, clean_json(meta))

        body = folder.bodies.get(scan.path.resolve(), pack, ("scan",))
        return Response(200, CONTENT_TYPE, body, {"Cache-Control": "no-cache"})

    def scan_render(self, data: dict) -> Response:
        """The scan's mesh from an orbit camera, with the given (or saved) landmarks."""
        from morphable.io.landmarks import read_landmarks

        folder = self.folder
        scan = folder.scan(data)
        camera = request_camera(data)
        mesh = folder.load_scan_mesh(scan)
        points = _points(data) if data.get("points") is not None else None
        if points is None:
            pts = folder.landmark_files(scan)["pts"]
            if pts.is_file():
                points = read_landmarks(pts).points
        mesh_points = None
        if points is not None and request_field(data, "landmarks", bool, True):
            mesh_points = texture_to_mesh(mesh, points)
        image = render_view(
            mesh,
            camera,
            wireframe=request_field(data, "wireframe", bool, False),
            textured=request_field(data, "textured", bool, True),
            landmarks=mesh_points,
            landmark_groups=None if mesh_points is None else point_groups(len(mesh_points)),
        )
        off = 0 if mesh_points is None else int(np.isnan(mesh_points[:, 0]).sum())
        return Response.json({"image": png_data_url(image), "n_off_surface": off})

    def save_landmarks(self, data: dict) -> Response:
        """Write the corrected ``.pts``, its ``.manual`` marker and the ``.mesh.csv``."""
        from morphable.io.landmarks import read_landmarks, write_landmarks
        from morphable.landmarks.run import landmark_mesh, write_mesh_landmarks
        from morphable.landmarks.schemes import SCHEME_112_GROUPS

        folder = self.folder
        scan = folder.scan(data)
        points = _points(data)
        mesh = folder.load_scan_mesh(scan)
        if mesh.texture is None:
            raise ApiError(422, f"{folder.name(scan.path)}: the scan has no texture image")
        h, w = mesh.texture.shape[:2]
        files = folder.landmark_files(scan)
        if files["pts"].is_file():
            try:
                expected = read_landmarks(files["pts"]).n_points
            except MorphableError:
                expected = None
            if expected is not None and len(points) != expected:
                raise ApiError(
                    400,
                    f"{len(points)} points given; "
                    f"{folder.file_name(files['pts'])} holds {expected}",
                )
        elif len(points) not in (68, 112):
            raise ApiError(400, f"{len(points)} points given; a new file needs 68 or 112")
        inside = (
            (points >= -0.5).all()
            and (points[:, 0] <= w - 0.5).all()
            and (points[:, 1] <= h - 0.5).all()
        )
        if not inside:
            raise ApiError(400, f"points must lie on the {w} x {h} texture image")
        groups = SCHEME_112_GROUPS if len(points) == 112 else {}
        landmarks = (
            Landmarks(points, "image", groups)
            if len(points) in (68, 112)
            else Landmarks(points, "image")
        )
        write_landmarks(files["pts"], landmarks)
        artefacts.mark_manual(files["manual"])
        written = [folder.file_name(files["pts"]), folder.file_name(files["manual"])]
        mesh_note = ""
        if mesh.uv is not None:
            mapping = artefacts.mesh_landmarks_mapping(files["mesh"])
            try:
                result = landmark_mesh(mesh, mapping=mapping, texture_landmarks=landmarks)
                write_mesh_landmarks(files["mesh"], result)
                written.append(folder.file_name(files["mesh"]))
            except (MorphableError, ValueError) as error:
                mesh_note = f"mesh landmarks not updated: {folder.relative(str(error))}"
        return Response.json({"written": written, "n_points": len(points), "note": mesh_note})
