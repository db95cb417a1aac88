"""`railc-hil web`: a live web view of every arm, served with the standard library's
http.server from a Zenoh subscriber (a ``Feed``), pushed to the pages as server-sent events.

    /                      every arm: state, pass, error per pass and joint (log scale), the
                           running pass's e(t) from the live samples, alerts
    /arm.html?robot=R&arm=A   one arm and its history (every stored run)
    /events                the SSE stream (railc_hil/web/hub.py has its messages)
    /api/runs?robot=R&arm=A            the arm's runs (history/run/*)
    /api/run?robot=R&arm=A&run=N       that run's pass summaries (run/N/iteration/*)
    /static/...            the page's own files and its chart library (uPlot, vendored by
                           scripts/vendor-web), shipped in the package (no CDN)

Read-only like the monitor: GET only, nothing reaches a robot. Peer strings reach the page as
JSON and are shown as text (never as HTML); the Content-Security-Policy allows this origin only.
"""

from __future__ import annotations

import argparse
import json
import logging
import re
import socket
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from urllib.parse import parse_qs, urlsplit

import zenoh

from railc_hil.telemetry.monitor import Feed, clean, open_waiting
from railc_hil.telemetry.publisher import TelemetryError, arm_prefix, decode_json
from railc_hil.web.hub import Hub, pass_json

log = logging.getLogger(__name__)
CHUNK = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")  # one key chunk, no wildcards (config.KeyChunk)
STATIC = {"index.html": "text/html", "arm.html": "text/html", "app.js": "text/javascript",
          "arm.js": "text/javascript", "charts.js": "text/javascript", "style.css": "text/css",
          "uPlot.iife.min.js": "text/javascript", "uPlot.min.css": "text/css"}  # uPlot: scripts/vendor-web
HEADERS = {"Content-Security-Policy": "default-src 'self'; img-src 'self' data:", "X-Content-Type-Options": "nosniff",
           "Cache-Control": "no-cache"}
QUERY_TIMEOUT = 5.0
SEND_TIMEOUT = 10.0  # s an event stream's write may block (the page not reading) before the page is let go


class BadRequest(ValueError):
    """A request this server does not answer; the message says why (400)."""


def static_file(name: str) -> bytes:
    return resources.files("railc_hil.web").joinpath("static", name).read_bytes()


def _arm(params: dict[str, list[str]]) -> tuple[str, str]:
    robot, arm = params.get("robot", [""])[0], params.get("arm", [""])[0]
    for what, value in (("robot", robot), ("arm", arm)):
        if not CHUNK.match(value):
            raise BadRequest(f"{what}: expected one key chunk (letters, digits, _ . -), got {value!r}")
    return robot, arm


def _get(session: zenoh.Session, selector: str) -> list[tuple[str, object]]:
    """(key, decoded JSON) of every ok reply, one per key (robot, history server or storage)."""
    out: dict[str, object] = {}
    for reply in session.get(selector, timeout=QUERY_TIMEOUT):
        if reply.ok is not None:
            out[str(reply.ok.key_expr)] = clean(decode_json(reply.ok.payload.to_bytes(), selector))
    return sorted(out.items())


def runs(session: zenoh.Session, robot: str, arm: str) -> list[dict]:
    return [info for _, info in _get(session, f"{arm_prefix(robot, arm)}/history/run/*")]


def run_passes(session: zenoh.Session, robot: str, arm: str, run_id: int) -> list[dict]:
    passes = [pass_json(m["summary"]) for _, m in _get(session, f"{arm_prefix(robot, arm)}/run/{run_id}/iteration/*")]
    return sorted(passes, key=lambda p: p["iteration"])


class WebView(ThreadingHTTPServer):
    """The HTTP server, its hub and the Zenoh session the history pages ask. It listens first and
    is given the session after (``attach``), so that an address it cannot listen on is one line
    at once, not an error after the wait for the router."""

    daemon_threads = True

    def __init__(self, address: tuple[str, int], session: zenoh.Session | None = None) -> None:
        self.hub: Hub | None = None
        self.feeder: threading.Thread | None = None
        self.address_family, resolved = resolve_listen(*address)
        try:
            super().__init__(resolved, Handler)
        except OSError as exc:  # taken, not this machine's
            raise TelemetryError(f"{listen_name(*address)}: {exc.strerror or exc}") from exc
        if session is not None:
            self.attach(session)

    def attach(self, session: zenoh.Session) -> None:
        """Start feeding the pages from ``session``."""
        self.session = session
        self.hub = Hub(Feed(session))
        self.feeder = threading.Thread(target=self.hub.run, name="railc-web-feed", daemon=True)
        self.feeder.start()

    def server_close(self) -> None:
        if self.hub is not None and self.feeder is not None:
            self.hub.stop.set()
            self.feeder.join(5)
            self.hub.feed.close()
        super().server_close()


def listen_name(host: str, port: int) -> str:
    return f"web --listen {f'[{host}]' if ':' in host else host}:{port}"


RESOLVE_TIMEOUT = 5.0  # s; the resolver's own retries against a DNS server that does not answer take 30


def resolve_listen(host: str, port: int) -> tuple[socket.AddressFamily, tuple[str, int]]:
    """(address family, numeric address) to listen on: an IPv6 address (``[::1]``) listens on
    IPv6. A host that does not resolve within RESOLVE_TIMEOUT is a TelemetryError."""
    found: list = []

    def resolve() -> None:
        try:
            found.append(socket.getaddrinfo(host, port, 0, socket.SOCK_STREAM, 0, socket.AI_PASSIVE)[0])
        except OSError as exc:  # socket.gaierror: an unknown host
            found.append(exc)

    worker = threading.Thread(target=resolve, name="railc-web-resolve", daemon=True)
    worker.start()
    worker.join(RESOLVE_TIMEOUT)
    if not found:
        raise TelemetryError(f"{listen_name(host, port)}: {host} did not resolve within {RESOLVE_TIMEOUT:g} s")
    if isinstance(found[0], OSError):
        raise TelemetryError(f"{listen_name(host, port)}: {found[0].strerror or found[0]}")
    family, _, _, _, address = found[0]
    return family, address[:2]


class Handler(BaseHTTPRequestHandler):
    server: WebView
    protocol_version = "HTTP/1.1"

    def log_message(self, format: str, *args: object) -> None:  # noqa: A002 (the base class's name)
        log.debug("%s " + format, self.address_string(), *args)

    def do_GET(self) -> None:  # noqa: N802 (http.server's name)
        url = urlsplit(self.path)
        params = parse_qs(url.query)
        try:
            if self.server.hub is None and url.path in ("/events", "/api/runs", "/api/run"):
                # listening, still waiting for the router: the pages say "connecting…" and try again
                self._send(HTTPStatus.SERVICE_UNAVAILABLE, b"waiting for the Zenoh router\n", "text/plain")
            elif url.path == "/events":
                self._events()
            elif url.path == "/api/runs":
                self._json(runs(self.server.session, *_arm(params)))
            elif url.path == "/api/run":
                try:
                    run_id = int(params.get("run", [""])[0])
                except ValueError:
                    raise BadRequest("run: expected an integer") from None
                self._json(run_passes(self.server.session, *_arm(params), run_id))
            else:
                name = {"/": "index.html", "/arm.html": "arm.html"}.get(url.path, url.path.removeprefix("/static/"))
                if name not in STATIC:
                    self._send(HTTPStatus.NOT_FOUND, b"not found\n", "text/plain")
                    return
                self._send(HTTPStatus.OK, static_file(name), STATIC[name])
        except BadRequest as exc:
            self._send(HTTPStatus.BAD_REQUEST, f"{exc}\n".encode(), "text/plain")
        except (BrokenPipeError, ConnectionResetError):
            pass

    def _send(self, status: HTTPStatus, body: bytes, kind: str) -> None:
        self.send_response(status)
        self.send_header("Content-Type", f"{kind}; charset=utf-8")
        self.send_header("Content-Length", str(len(body)))
        for name, value in HEADERS.items():
            self.send_header(name, value)
        self.end_headers()
        self.wfile.write(body)

    def _json(self, value: object) -> None:
        self._send(HTTPStatus.OK, json.dumps(value, allow_nan=False).encode(), "application/json")

    def _events(self) -> None:
        self.send_response(HTTPStatus.OK)
        self.send_header("Content-Type", "text/event-stream; charset=utf-8")
        for name, value in HEADERS.items():
            self.send_header(name, value)
        self.send_header("Connection", "close")
        self.end_headers()
        self.close_connection = True
        hub = self.server.hub
        page = hub.connect()
        self.connection.settimeout(SEND_TIMEOUT)  # a page that stops reading is let go, never waited for
        try:
            self.wfile.write(b"retry: 1000\n\n")
            for chunk in hub.stream(page):
                if self.server.hub.stop.is_set():
                    return
                self.wfile.write(chunk or b": alive\n\n")
                self.wfile.flush()
        except TimeoutError:
            log.debug("%s: an event stream not read for %g s, closed", self.address_string(), SEND_TIMEOUT)
        finally:
            hub.disconnect(page)


def cmd_web(args: argparse.Namespace) -> int:
    server = WebView(args.listen)  # listening before the wait for the router: a bad --listen says so at once
    # Serving while the router is awaited: the page loads and says "connecting…" (its /events
    # answers 503 until the session is attached), rather than a browser left waiting on the socket.
    serving = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.25}, name="railc-web-http",
                               daemon=True)
    serving.start()
    host, port = server.server_address[:2]
    print(f"web: http://{f'[{host}]' if ':' in host else host}:{port}/ (Ctrl-C quits)", flush=True)
    session = None
    try:
        session = open_waiting(args.connect, args.zenoh_config, None)
        server.attach(session)
        serving.join()
    except KeyboardInterrupt:
        pass
    finally:
        server.shutdown()
        server.server_close()
        if session is not None:
            session.close()
    return 0
