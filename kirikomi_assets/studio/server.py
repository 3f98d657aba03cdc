"""The studio's local web server (stdlib ``http.server``), bound to 127.0.0.1 only.

Security (the issue's contract):

* every request carries the session's random token (``secrets.token_urlsafe``): in the page's address
  (``?token=``), then in a cookie the page's response sets (``kirikomi_<port>``, HttpOnly, SameSite=Strict) so
  the page's scripts and model load, and in the ``X-Kirikomi-Token`` header of every API call; without it:
  403. POST requests need the header (a cookie alone is not enough, so another site cannot post for the
  user), and the ``Host`` header must name this server (no DNS rebinding). A page opened by the cookie alone
  (``http://127.0.0.1:PORT/`` again in the same browser) is redirected to its address with the token, so its
  scripts have the token for their API calls; no other origin can read that address. A page refused answers a
  short HTML hint (open the address the command printed), API calls a JSON error;
* only the package's page files (``static/``, resolved inside it, no dot-files, no traversal) and this
  session's model are served; anything else is 404;
* request bodies are JSON objects of at most :data:`MAX_BODY_BYTES`, checked against the parameter
  schema before anything runs; a bad one answers 400 with a message and nothing is written;
* Save writes only under the session's OUT folder, atomically (the session's ``save``).
"""

from __future__ import annotations

import base64
import hashlib
import html
import json
import re
import secrets
import threading
from collections.abc import Callable
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path
from urllib.parse import parse_qs, urlencode, urlsplit

from ..errors import KirikomiError
from .session import StudioSession

HOST = "127.0.0.1"
MAX_BODY_BYTES = 64 * 1024
STATIC_ROOT = Path(str(resources.files("kirikomi_assets.studio").joinpath("static")))
# pages get the session cookie and a CSP naming their import map; the example sits among the static files, so
# its relative paths work from here and from any plain web server of the static folder
PAGES = {"/": "studio.html", "/index.html": "studio.html", "/static/example.html": "example.html"}
CONTENT_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
                 ".css": "text/css; charset=utf-8", ".json": "application/json", ".png": "image/png",
                 ".md": "text/plain; charset=utf-8", "": "text/plain; charset=utf-8"}
_IMPORT_MAP = re.compile(rb'<script type="importmap">(.*?)</script>', re.S)


class RequestError(Exception):
    """An HTTP error answer: status and message."""

    def __init__(self, status: HTTPStatus, message: str):
        super().__init__(message)
        self.status = status


class _Redirect(Exception):
    def __init__(self, location: str):
        super().__init__(location)
        self.location = location


def _static_file(relative: str) -> Path:
    """The page file at ``relative`` inside :data:`STATIC_ROOT`, or 404 (no traversal, no dot-files)."""
    parts = relative.split("/")
    if not relative or any(p in ("", ".", "..") or p.startswith(".") or "\\" in p for p in parts):
        raise RequestError(HTTPStatus.NOT_FOUND, "not found")
    path = (STATIC_ROOT / relative).resolve()
    root = STATIC_ROOT.resolve()
    if root not in path.parents or not path.is_file():
        raise RequestError(HTTPStatus.NOT_FOUND, "not found")
    return path


class StudioServer:
    """Serves one :class:`StudioSession` on 127.0.0.1 with a fresh token.

    Args:
        session: the loaded session.
        port: the port (0: any free one).
        log: called with one line per failed request (4xx/5xx) and with the session's notices at start, or None
            for silence (the library never prints).
    """

    def __init__(self, session: StudioSession, port: int = 0, log: Callable[[str], None] | None = None):
        if not isinstance(port, int) or not 0 <= port <= 65535:
            raise KirikomiError(f"studio: --port must be in 0..65535, got {port!r}")
        self.session = session
        self.token = secrets.token_urlsafe(24)
        self.log = log
        handler = type("Handler", (_Handler,), {"studio": self})
        try:
            self.httpd = ThreadingHTTPServer((HOST, port), handler)
        except OSError as exc:
            raise KirikomiError(f"studio: cannot listen on {HOST}:{port} ({exc.strerror or exc})") from exc
        self.httpd.daemon_threads = True
        self._thread: threading.Thread | None = None

    @property
    def port(self) -> int:
        return int(self.httpd.server_address[1])

    @property
    def url(self) -> str:
        return f"http://{HOST}:{self.port}/?token={self.token}"

    @property
    def cookie_name(self) -> str:
        return f"kirikomi_{self.port}"

    def start(self) -> StudioServer:
        """Serve in a background thread; returns self."""
        self._thread = threading.Thread(target=self.httpd.serve_forever, name="kirikomi-studio", daemon=True)
        self._thread.start()
        if self.log is not None:
            for notice in self.session.notices:
                self.log(f"studio: {notice}")
        return self

    def stop(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
        if self._thread is not None:
            self._thread.join(timeout=5)

    def __enter__(self) -> StudioServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


class _Handler(BaseHTTPRequestHandler):
    studio: StudioServer
    server_version = "kirikomi-studio"
    sys_version = ""
    protocol_version = "HTTP/1.1"

    # ------------------------------------------------------------------------------------------------
    def log_message(self, format: str, *args) -> None:  # noqa: A002 - the base class's name
        if self.studio.log is not None:
            self.studio.log(f"{self.command} {self.path.split('?')[0]} {format % args}")

    def log_request(self, code="-", size="-") -> None:
        # a line per request buried the messages that matter: only refused or failed requests are logged
        if isinstance(code, HTTPStatus):
            code = code.value
        if str(code).isdigit() and int(code) >= 400:
            super().log_request(code, size)

    def _cookie_ok(self) -> bool:
        for item in self.headers.get("Cookie", "").split(";"):
            name, _, value = item.strip().partition("=")
            if name == self.studio.cookie_name:
                return secrets.compare_digest(value, self.studio.token)
        return False

    def _token_ok(self, query: dict, header_only: bool = False) -> bool:
        token = self.studio.token
        given = self.headers.get("X-Kirikomi-Token", "")
        if given:
            return secrets.compare_digest(given, token)
        if header_only:
            return False
        if "token" in query:
            return secrets.compare_digest(query["token"][0], token)
        return self._cookie_ok()

    def _host_ok(self) -> bool:
        host = self.headers.get("Host", "")
        return host in (f"{HOST}:{self.studio.port}", f"localhost:{self.studio.port}")

    def _send(self, status: HTTPStatus, body: bytes, content_type: str, extra: dict | None = None) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("Referrer-Policy", "no-referrer")
        for key, value in (extra or {}).items():
            self.send_header(key, value)
        if self.close_connection:
            self.send_header("Connection", "close")
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, status: HTTPStatus, data: dict) -> None:
        self._send(status, json.dumps(data).encode("utf-8"), "application/json")

    def _error(self, status: HTTPStatus, message: str) -> None:
        if self._is_page_load():
            # a person looks at this answer, not a script: say what to do in words
            address = f"http://{HOST}:{self.studio.port}/?token=…"
            hint = (f"open the address <code>kirikomi studio</code> printed (the line <code>studio: {address}</code>; "
                    "the first line on its standard output)" if status == HTTPStatus.FORBIDDEN else
                    "the studio's page is at the address <code>kirikomi studio</code> printed")
            body = (f"<!doctype html><meta charset=utf-8><title>kirikomi studio: {int(status)}</title>"
                    f"<p>kirikomi studio: {html.escape(message)}.</p><p>{hint}.</p>\n").encode()
            self._send(status, body, CONTENT_TYPES[".html"])
            return
        self._json(status, {"error": message, "status": int(status)})

    def _is_page_load(self) -> bool:
        """A browser opening an address (not the page's scripts fetching): the page paths, or a navigation."""
        path = urlsplit(self.path).path
        return self.command in ("GET", "HEAD") and (
            path in PAGES or self.headers.get("Sec-Fetch-Mode", "") == "navigate")

    def _guard(self, post: bool = False) -> tuple[str, dict]:
        url = urlsplit(self.path)
        query = parse_qs(url.query)
        if not self._host_ok():
            raise RequestError(HTTPStatus.FORBIDDEN, "wrong Host header for this studio")
        if not self._token_ok(query, header_only=post):
            raise RequestError(HTTPStatus.FORBIDDEN, "missing or wrong session token")
        if url.path in PAGES and "token" not in query and not post:
            # let in by the cookie alone: the page's scripts need the token in its address for their API calls
            target = url.path + "?" + urlencode([("token", self.studio.token), *(
                (k, v) for k, values in query.items() for v in values)])
            raise _Redirect(target)
        return url.path, query

    def _handle(self, method: Callable[[], None]) -> None:
        try:
            method()
        except _Redirect as exc:
            self._send(HTTPStatus.SEE_OTHER, b"", "text/plain; charset=utf-8", {"Location": exc.location})
        except (RequestError, KirikomiError) as exc:
            # an unread or bad body may still sit in the socket: answer, then close the connection
            self.close_connection = True
            self._error(exc.status if isinstance(exc, RequestError) else HTTPStatus.BAD_REQUEST, str(exc))
        except (BrokenPipeError, ConnectionResetError):
            pass

    # ------------------------------------------------------------------------------------------------
    def do_GET(self) -> None:  # noqa: N802 - http.server's name
        self._handle(self._get)

    def do_HEAD(self) -> None:  # noqa: N802
        self._handle(self._get)

    def do_POST(self) -> None:  # noqa: N802
        self._handle(self._post)

    def _other(self) -> None:
        self._handle(lambda: (self._guard(), self._error(HTTPStatus.METHOD_NOT_ALLOWED, "method not allowed")))

    do_PUT = do_DELETE = do_PATCH = do_OPTIONS = _other  # noqa: N815

    def _get(self) -> None:
        path, _ = self._guard()
        if path in PAGES:
            self._page(PAGES[path])
        elif path.startswith("/static/"):
            file = _static_file(path[len("/static/"):])
            self._send(HTTPStatus.OK, file.read_bytes(), CONTENT_TYPES.get(file.suffix, "application/octet-stream"))
        elif path == f"/asset/{self.studio.session.model_name}":
            self._send(HTTPStatus.OK, self.studio.session.model_bytes, "model/gltf-binary")
        elif path == "/api/state":
            self._json(HTTPStatus.OK, self.studio.session.state())
        else:
            raise RequestError(HTTPStatus.NOT_FOUND, "not found")

    def _page(self, name: str) -> None:
        body = _static_file(name).read_bytes()
        hashes = " ".join("'sha256-" + base64.b64encode(hashlib.sha256(m.group(1)).digest()).decode() + "'"
                          for m in _IMPORT_MAP.finditer(body))
        csp = (f"default-src 'self'; script-src 'self' {hashes}; img-src 'self' blob: data:; "
               "connect-src 'self' blob: data:; style-src 'self' 'unsafe-inline'; object-src 'none'; "
               "base-uri 'none'; frame-ancestors 'none'")
        cookie = f"{self.studio.cookie_name}={self.studio.token}; Path=/; HttpOnly; SameSite=Strict"
        self._send(HTTPStatus.OK, body, CONTENT_TYPES[".html"], {"Set-Cookie": cookie,
                                                                 "Content-Security-Policy": csp})

    def _body(self) -> object:
        if "application/json" not in self.headers.get("Content-Type", ""):
            raise RequestError(HTTPStatus.BAD_REQUEST, "request body must be JSON (Content-Type: application/json)")
        try:
            length = int(self.headers.get("Content-Length", ""))
        except ValueError as exc:
            raise RequestError(HTTPStatus.BAD_REQUEST, "request needs a Content-Length") from exc
        if length < 0 or length > MAX_BODY_BYTES:
            raise RequestError(HTTPStatus.BAD_REQUEST, f"request body of {length} bytes is over the limit of "
                                                       f"{MAX_BODY_BYTES} bytes")
        raw = self.rfile.read(length)
        try:
            return json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
            raise RequestError(HTTPStatus.BAD_REQUEST, f"request body is not valid JSON ({exc})") from exc

    def _post(self) -> None:
        path, _ = self._guard(post=True)
        routes = {"/api/validate": self._validate, "/api/save": self._save, "/api/refit": self._refit,
                  "/api/pick": self._pick, "/api/check": self._check, "/api/pose": self._pose}
        if path not in routes:
            raise RequestError(HTTPStatus.NOT_FOUND, "not found")
        body = self._body()
        if not isinstance(body, dict):
            raise RequestError(HTTPStatus.BAD_REQUEST, "request body must be a JSON object")
        self._json(HTTPStatus.OK, routes[path](body))

    def _check(self, body: dict) -> dict:
        setup = self.studio.session.settings_setup(body, "check")
        return {"params": setup.params.to_dict(),
                "sphere": {"center": setup.sphere.center.tolist(), "radius": setup.sphere.radius}}

    def _validate(self, body: dict) -> dict:
        return self.studio.session.validate(body)

    def _save(self, body: dict) -> dict:
        return self.studio.session.save(body)

    def _refit(self, body: dict) -> dict:
        hair, exclude = body.get("hair", []), body.get("exclude", [])
        if set(body) - {"hair", "exclude"} or not isinstance(hair, list) or not isinstance(exclude, list):
            raise RequestError(HTTPStatus.BAD_REQUEST, "refit takes {\"hair\": [part, ...], \"exclude\": [part, ...]}")
        return self.studio.session.refit(hair, exclude)

    def _pose(self, body: dict) -> dict:
        return self.studio.session.pose(body.get("time"))

    def _pick(self, body: dict) -> dict:
        return {"part": self.studio.session.pick(body.get("mesh"), body.get("primitive"), body.get("face"))}
