"""The JSON API of ``morphable serve``: what the pages ask for, answered from the served folder.

:class:`Api` routes each request to the handlers of one tool, each in its own module,
all over one :class:`~morphable.serve.folder.ServedFolder`:

- :mod:`morphable.serve.review`: landmark review and editing, scans in QA order;
- :mod:`morphable.serve.viewer`: scan, registered and other meshes;
- :mod:`morphable.serve.explorer`: model sliders, emotion directions, face export.

What they share: request fields and answers (:mod:`morphable.serve.answers`), the served
folder, its walking and caches (:mod:`morphable.serve.folder`), path safety
(:mod:`morphable.serve.paths`) and the reading of other stages' files
(:mod:`morphable.serve.artefacts`).

Every handler takes the request's decoded query (``GET``) or JSON body (``POST``) and
returns a :class:`Response`; every failure is an :class:`ApiError` turned into a JSON
``{"error": "..."}`` answer with an HTTP status, so the page can show the message and
the server goes on:

===  ===================================================================  ===========
403  a path outside the served folder (:mod:`morphable.serve.paths`)      PathRefused
404  no such file, scan or route                                          not found
400  a malformed request (missing field, wrong type, out of range)        bad request
422  a file that cannot be read (the reader's one-line message)           bad file
500  anything else (a bug): the message, and the server keeps serving     server
===  ===================================================================  ===========

Meshes and model bases are sent as typed arrays (:mod:`morphable.serve.binary`,
:func:`~morphable.serve.answers.mesh_arrays`,
:meth:`~morphable.serve.explorer.Explorer.model_data`): the pages draw and morph them
with WebGL2. The PNG render routes stay for scripts and the benchmark.

Messages name files relative to the served folder, and files of the landmark folder
(``landmarks``, the ``--landmarks DIR`` of ``morphable serve``) as
``<landmarks>/<scan id>.pts`` (:data:`morphable.serve.paths.LANDMARKS_LABEL`): that
folder's real path is never sent. Only the review writes, and only a scan's landmark
files (:mod:`morphable.serve.review`).
"""

from __future__ import annotations

import os
from collections.abc import Callable

from morphable.errors import MorphableError
from morphable.serve.answers import ApiError, Response
from morphable.serve.explorer import Explorer
from morphable.serve.folder import ServedFolder
from morphable.serve.paths import PathRefused
from morphable.serve.review import Review
from morphable.serve.viewer import Viewer

__all__ = ["Api", "ApiError", "Response"]


class Api:
    """The handlers of ``morphable serve`` for one served folder.

    Parameters
    ----------
    root : path-like
        The served folder (:class:`~morphable.serve.folder.ServedFolder`).
    landmarks : path-like, keyword-only, optional
        The folder of the scans' landmark files and QA report (``morphable landmark ROOT
        --out landmarks``); default beside each scan, QA report in ``root``.

    Attributes
    ----------
    folder : ServedFolder
    review : Review
    viewer : Viewer
    explorer : Explorer
    routes : dict
        ``(method, route) -> handler``.
    """

    def __init__(self, root: str | os.PathLike, *, landmarks: str | os.PathLike | None = None):
        self.folder = ServedFolder(root, landmarks=landmarks)
        self.review = Review(self.folder)
        self.viewer = Viewer(self.folder)
        self.explorer = Explorer(self.folder)
        self.routes: dict[tuple[str, str], Callable[[dict], Response]] = {
            ("GET", "/api/info"): self.info,
            **self.review.routes(),
            **self.viewer.routes(),
            **self.explorer.routes(),
        }

    def handle(self, method: str, route: str, data: dict) -> Response:
        """Answer one API request; never raises (errors become JSON answers)."""
        handler = self.routes.get((method, route))
        if handler is None:
            known = any(r == route for _, r in self.routes)
            status, message = (405, f"{method} not allowed here") if known else (404, "no such API")
            return Response.json({"error": f"{route}: {message}"}, status)
        relative = self.folder.relative
        try:
            return handler(data)
        except ApiError as error:
            return Response.json({"error": relative(error.message)}, error.status)
        except PathRefused as error:
            return Response.json({"error": relative(str(error))}, 403)
        except (FileNotFoundError, KeyError) as error:
            text = error.args[0] if isinstance(error, KeyError) and error.args else str(error)
            if isinstance(error, FileNotFoundError) and error.filename:
                text = f"{error.filename}: no such file"
            return Response.json({"error": relative(str(text))}, 404)
        except (MorphableError, OSError) as error:
            return Response.json({"error": relative(str(error))}, 422)
        except Exception as error:  # a bug: say so, keep serving
            message = f"internal error ({type(error).__name__}: {error})"
            return Response.json({"error": relative(message)}, 500)

    def info(self, data: dict) -> Response:
        """The served folder's name and what the pages can show."""
        from morphable.errors import DatasetError

        folder = self.folder
        n_scans, layout, problem = 0, None, ""
        try:
            dataset = folder.find_dataset(refresh=True)
            n_scans, layout = len(dataset), dataset.layout
        except DatasetError as error:
            problem = folder.relative(str(error))
        return Response.json(
            {
                "root": folder.root.name,
                "n_scans": n_scans,
                "layout": layout,
                "problem": problem,
                # the landmark folder's name only, never its path (None: beside the scans)
                "landmarks": None if folder.landmarks is None else folder.landmarks.name,
            }
        )
