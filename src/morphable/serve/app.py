"""The HTTP server of ``morphable serve``: static pages and the JSON API, standard library only.

:class:`http.server.ThreadingHTTPServer` answers each request in its own thread.

``GET /``, ``/review``, ``/viewer``, ``/explorer``
    The pages (``static/*.html``); ``GET /static/<name>`` their scripts and style sheet.
    Only the files shipped in the package's ``static`` folder are served, by name.
``GET /api/...``, ``POST /api/...``
    :class:`morphable.serve.api.Api`. Query strings are percent-decoded once; ``POST``
    bodies are JSON objects of at most :data:`MAX_BODY` bytes with
    ``Content-Type: application/json``.

Bound to ``127.0.0.1`` by default. On a loopback address requests must also carry a
``Host`` header naming the loopback address or ``localhost`` (so a web page elsewhere
cannot reach the server through a DNS name re-pointed at 127.0.0.1), and a ``POST``
that says where it comes from (``Origin``) must come from the server itself.
"""

from __future__ import annotations

import json
import sys
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

from morphable.serve.api import Api, Response

__all__ = ["MAX_BODY", "make_server", "serve", "start_in_thread"]

#: Largest POST body accepted, bytes.
MAX_BODY = 4 * 1024 * 1024
_PAGES = {"/": "index.html", "/review": "review.html", "/viewer": "viewer.html",
          "/explorer": "explorer.html"}  # fmt: skip
_TYPES = {
    ".html": "text/html; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".svg": "image/svg+xml",
}
_LOOPBACK = ("127.0.0.1", "localhost", "::1")


def _static_files() -> dict[str, bytes]:
    folder = resources.files("morphable.serve") / "static"
    return {
        entry.name: entry.read_bytes()
        for entry in folder.iterdir()
        if entry.is_file() and Path(entry.name).suffix in _TYPES
    }


class _Handler(BaseHTTPRequestHandler):
    server_version = "morphable-serve"
    protocol_version = "HTTP/1.1"
    api: Api
    static: dict[str, bytes]
    quiet: bool = True

    def log_message(self, format, *args):  # the base class's signature
        if not self.quiet:
            sys.stderr.write(f"{self.address_string()} - {format % args}\n")

    def _send(self, response: Response) -> None:
        self.send_response(response.status)
        self.send_header("Content-Type", response.content_type)
        self.send_header("Content-Length", str(len(response.body)))
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("Referrer-Policy", "no-referrer")
        for key, value in response.headers.items():
            self.send_header(key, value)
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(response.body)

    def _error(self, status: int, message: str) -> None:
        self._send(Response.json({"error": message}, status))

    def _host_ok(self) -> bool:
        host, port = self.server.server_address[:2]
        if host not in ("127.0.0.1", "::1"):
            return True  # bound on purpose to another address (--host): no name check
        allowed = {f"{name}:{port}" for name in ("127.0.0.1", "localhost", "[::1]")}
        return self.headers.get("Host", "") in allowed

    def _dispatch(self, method: str) -> None:
        try:
            if not self._host_ok():
                self._error(HTTPStatus.FORBIDDEN, "unexpected Host header")
                return
            parts = urlsplit(self.path)
            route = parts.path
            if route == "/favicon.ico":
                self._send(Response(204, "image/x-icon", b""))
                return
            if method == "GET" and route in _PAGES:
                route = "/static/" + _PAGES[route]
            if method == "GET" and route.startswith("/static/"):
                name = route[len("/static/") :]
                body = self.static.get(name)
                if body is None:
                    self._error(HTTPStatus.NOT_FOUND, f"{route}: no such page")
                    return
                kind = _TYPES[Path(name).suffix]
                self._send(Response(200, kind, body, {"Cache-Control": "no-cache"}))
                return
            if not route.startswith("/api/"):
                self._error(HTTPStatus.NOT_FOUND, f"{route}: no such page")
                return
            if method == "GET":
                query = parse_qs(parts.query, keep_blank_values=True)
                data = {key: values[-1] for key, values in query.items()}
            else:
                data = self._json_body()
                if data is None:
                    return
            self._send(self.api.handle(method, route, data))
        except (BrokenPipeError, ConnectionResetError):
            pass  # the browser went away

    def _json_body(self) -> dict | None:
        origin = self.headers.get("Origin")
        if origin is not None and self._host_ok():
            host = self.headers.get("Host", "")
            if origin not in (f"http://{host}",):
                self._error(HTTPStatus.FORBIDDEN, "cross-origin request refused")
                return None
        kind = self.headers.get("Content-Type", "").split(";")[0].strip().lower()
        if kind != "application/json":
            self._error(HTTPStatus.UNSUPPORTED_MEDIA_TYPE, "POST bodies must be application/json")
            return None
        try:
            length = int(self.headers.get("Content-Length", ""))
        except ValueError:
            self._error(HTTPStatus.LENGTH_REQUIRED, "Content-Length required")
            return None
        if length < 0 or length > MAX_BODY:
            self.close_connection = True
            self._error(HTTPStatus.REQUEST_ENTITY_TOO_LARGE, f"body over {MAX_BODY} bytes")
            return None
        raw = self.rfile.read(length)
        try:
            data = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as error:
            self._error(HTTPStatus.BAD_REQUEST, f"body is not JSON ({error})")
            return None
        if not isinstance(data, dict):
            self._error(HTTPStatus.BAD_REQUEST, "body must be a JSON object")
            return None
        return data

    def do_GET(self) -> None:  # noqa: N802 - the base class's name
        self._dispatch("GET")

    def do_HEAD(self) -> None:  # noqa: N802
        self._dispatch("GET")

    def do_POST(self) -> None:  # noqa: N802
        self._dispatch("POST")


def make_server(
    root: str | Path,
    *,
    landmarks: str | Path | None = None,
    host: str = "127.0.0.1",
    port: int = 0,
    quiet: bool = True,
) -> ThreadingHTTPServer:
    """A server for ``root`` bound to ``host:port`` (port 0: any free port), not started.

    ``landmarks``: the folder of the scans' landmark files (``morphable landmark ROOT
    --out landmarks``; :class:`~morphable.serve.api.Api`), default beside the scans.

    Raises
    ------
    morphable.errors.MorphableError
        ``root`` or ``landmarks`` is not a folder.
    OSError
        The address is taken or cannot be bound.
    """
    api = Api(root, landmarks=landmarks)
    handler = type(
        "Handler", (_Handler,), {"api": api, "static": _static_files(), "quiet": quiet}
    )
    server = ThreadingHTTPServer((host, port), handler)
    server.daemon_threads = True
    return server


def start_in_thread(root: str | Path, **options) -> tuple[ThreadingHTTPServer, str]:
    """Start a server in a daemon thread; returns it and its base URL (for tests).

    Call ``server.shutdown()`` and ``server.server_close()`` when done.
    """
    server = make_server(root, **options)
    thread = threading.Thread(
        target=server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True
    )
    thread.start()
    host, port = server.server_address[:2]
    return server, f"http://{host}:{port}"


def serve(root: str | Path, *, landmarks: str | Path | None = None, host: str = "127.0.0.1",
          port: int = 8765, announce=print) -> None:  # fmt: skip
    """Serve ``root`` until interrupted (Ctrl-C); landmark files in ``landmarks`` if given.

    BLAS (numpy's linear algebra) runs on one thread in this process: the server answers
    each request in a thread of its own, and a page asks for several files at once, so
    BLAS threads on top of those oversubscribe the cores. On the 2-core benchmark machine,
    loaded, the model explorer's first request (reading a 25k-vertex 20 + 20 component
    model, whose QR re-orthonormalisation is BLAS) took 0.35 s with one BLAS thread and
    1.4 to 6.3 s with the default two.
    """
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1, user_api="blas")
    server = make_server(root, landmarks=landmarks, host=host, port=port, quiet=False)
    bound_host, bound_port = server.server_address[:2]
    announce(f"serving {Path(root).resolve()} at http://{bound_host}:{bound_port}/ (Ctrl-C stops)")
    if landmarks is not None:
        announce(f"landmark files and QA report: {Path(landmarks).resolve()}")
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
