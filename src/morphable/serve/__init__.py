"""``morphable serve``: local browser tools — landmark review, mesh viewer, model explorer.

See ``docs/serve.md``. :func:`~morphable.serve.app.serve` runs the server;
:class:`~morphable.serve.api.Api` routes each request to the handlers of
:mod:`~morphable.serve.review`, :mod:`~morphable.serve.viewer` or
:mod:`~morphable.serve.explorer`, over one :class:`~morphable.serve.folder.ServedFolder`;
:mod:`morphable.serve.paths` keeps every request inside the served folder, and
:mod:`morphable.serve.artefacts` is the one place other stages' files are read.
"""

from morphable.serve.app import make_server, serve, start_in_thread

__all__ = ["make_server", "serve", "start_in_thread"]
