"""``morphable serve``: local browser tools — landmark review, mesh viewer, model explorer.

See ``docs/serve.md``. :func:`~morphable.serve.app.serve` runs the server;
:class:`~morphable.serve.api.Api` holds the handlers; :mod:`morphable.serve.paths`
keeps every request inside the served folder.
"""

from morphable.serve.app import make_server, serve, start_in_thread

__all__ = ["make_server", "serve", "start_in_thread"]
