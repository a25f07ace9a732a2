"""The console's web server (aiohttp): the login, the page's websocket and the static files.

Routes: ``GET /`` the page; ``GET /static/<file>`` its scripts and style (package data,
nothing from elsewhere); ``POST /api/login`` (JSON ``{"user", "password"}``: a cookie
``backhoe_console`` with the session's token, HttpOnly, SameSite=Strict, Secure over TLS);
``POST /api/logout``; ``GET /api/me``; ``GET /ws`` the page's websocket (the cookie's session
only, from the console's own origin).

Over the websocket (JSON text messages, each with ``t``): the server sends ``hello`` (the
user, the role, the machine's `query/config`, the events kept), ``state`` and ``event`` (the
machine's, as sent), ``ping`` (every PAGE_PING_S), ``reply`` and ``query`` (answers, with the
page's ``id``), ``presence`` (whether this page holds the deadman, and why not) and
``expired``; the page sends ``ready`` (once it has taken in the product model: an
operator's presence begins then), ``pong`` (its beat: an operator's page holds its presence
while it answers), ``cmd`` {``id``, ``verb``, ``args``} and ``query`` {``id``, ``name``,
``params``}. A viewer's command is refused E_VIEWER by the console; every other reply is the
machine's. A login's token never goes into a URL or a log line.
"""

from __future__ import annotations

import asyncio
import collections
import json
import logging
import ssl
import time
from importlib import resources
from typing import Any, Callable

from aiohttp import WSMsgType, web

from daemon.operator import schema
from daemon.operator.console.auth import LoginRefused, LoginSession, SessionStore
from daemon.operator.console.link import PAGE_PING_S, error_reply

log = logging.getLogger("backhoe.console")

COOKIE = "backhoe_console"
E_VIEWER = "E_VIEWER"  # console side: a viewer's login commands nothing
E_LOGIN = "E_LOGIN"  # console side: no login, or it expired
EVENTS_KEPT = 100  # the machine's last events, sent to a page when it connects
MAX_MESSAGE_BYTES = 64 * 1024
STATIC_FILES = {"index.html": "text/html", "console.css": "text/css", "app.js": "text/javascript",
                "views.js": "text/javascript", "scene3d.js": "text/javascript"}
VERBS = ("enable", "disable", "select_pattern", "set_depth", "set_truck", "set_unload_speed", "end_pass", "start",
         "pause", "resume", "stop", "estop", "reset", "load_survey", "finish")
QUERIES = ("config", "status", "design", "terrain", "records")


def _static(name: str) -> bytes:
    return resources.files("daemon.operator.console").joinpath("static", name).read_bytes()


class _Page:
    """One open page: its socket, its login, its presence (operators) and what waits to be sent."""

    def __init__(self, ws: web.WebSocketResponse, login: LoginSession):
        self.ws = ws
        self.login = login
        self.presence = None
        self.state: str | None = None  # the newest state sample not yet sent (older ones are dropped)
        self.events: collections.deque[str] = collections.deque(maxlen=EVENTS_KEPT)
        self.wake = asyncio.Event()
        self.answers: set[asyncio.Task] = set()  # commands and queries being answered


class Console:
    """The console's application over a `MachineLink` (or anything with its methods: the
    unit tests give a fake); `clock` is the login sessions' time."""

    def __init__(self, link, store: SessionStore, machine_id: str, tls: bool = False,
                 clock: Callable[[], float] = time.monotonic):
        self.link = link
        self.store = store
        self.machine_id = machine_id
        self.tls = tls
        self.clock = clock
        self.pages: set[_Page] = set()
        self.events: collections.deque[str] = collections.deque(maxlen=EVENTS_KEPT)
        self.config: dict[str, Any] | None = None
        self.loop: asyncio.AbstractEventLoop | None = None

    def app(self) -> web.Application:
        app = web.Application(client_max_size=MAX_MESSAGE_BYTES, middlewares=[self._headers])
        app.router.add_get("/", self._index)
        app.router.add_get("/static/{name}", self._file)
        app.router.add_post("/api/login", self._login)
        app.router.add_post("/api/logout", self._logout)
        app.router.add_get("/api/me", self._me)
        app.router.add_get("/ws", self._socket)
        app.on_startup.append(self._startup)
        app.on_shutdown.append(self._shutdown)
        return app

    async def _startup(self, app: web.Application) -> None:
        self.loop = asyncio.get_running_loop()
        self.link.listen(self._on_sample)

    async def _shutdown(self, app: web.Application) -> None:
        for page in list(self.pages):
            await page.ws.close(code=1001, message=b"the console stops")

    # -- HTTP ---------------------------------------------------------------------------------

    @web.middleware
    async def _headers(self, request: web.Request, handler):
        response = await handler(request)
        host = request.host
        response.headers["Content-Security-Policy"] = (
            "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
            f"connect-src 'self' ws://{host} wss://{host}; frame-ancestors 'none'; base-uri 'none'; form-action 'none'")
        response.headers["X-Frame-Options"] = "DENY"
        response.headers["X-Content-Type-Options"] = "nosniff"
        response.headers["Referrer-Policy"] = "no-referrer"
        response.headers["Cache-Control"] = "no-store"
        return response

    async def _index(self, request: web.Request) -> web.Response:
        return web.Response(body=_static("index.html"), content_type="text/html", charset="utf-8")

    async def _file(self, request: web.Request) -> web.Response:
        name = request.match_info["name"]
        if name not in STATIC_FILES:
            raise web.HTTPNotFound()
        return web.Response(body=_static(name), content_type=STATIC_FILES[name], charset="utf-8")

    def _login_of(self, request: web.Request) -> LoginSession | None:
        return self.store.get(request.cookies.get(COOKIE), self.clock())

    def _same_origin(self, request: web.Request) -> bool:
        origin = request.headers.get("Origin")
        if origin is None:
            return True  # not a browser's cross-site request (browsers send Origin on POST and websockets)
        return origin in (f"http://{request.host}", f"https://{request.host}")

    async def _login(self, request: web.Request) -> web.Response:
        if not self._same_origin(request):
            return web.json_response(error_reply(E_LOGIN, "login from another site refused"), status=403)
        try:
            body = await request.json()
            user, password = body["user"], body["password"]
            if not isinstance(user, str) or not isinstance(password, str):
                raise TypeError
        except (ValueError, KeyError, TypeError):
            return web.json_response(error_reply(schema.E_INVALID, 'login: send {"user": ..., "password": ...}'), status=400)
        try:
            login = self.store.login(user, password, self.clock())
        except LoginRefused as exc:
            log.warning("console: login refused for user %r from %s: %s", user[:64], request.remote, exc.reason)
            return web.json_response(error_reply(E_LOGIN, exc.reason), status=401)
        log.info("console: %s logged in from %s (%s%s)", login.user, request.remote, login.role,
                 f", operator {login.operator_id}" if login.operator_id else "")
        response = web.json_response(self._who(login))
        response.set_cookie(COOKIE, login.token, httponly=True, samesite="Strict", secure=self.tls, path="/",
                            max_age=int(self.store.max_s))
        return response

    def _who(self, login: LoginSession) -> dict[str, Any]:
        return {"v": schema.VERSION, "ok": True, "user": login.user, "role": login.role, "operator_id": login.operator_id,
                "machine_id": self.machine_id, "expires_in_s": self.store.remaining_s(login, self.clock())}

    async def _logout(self, request: web.Request) -> web.Response:
        login = self._login_of(request)
        if login is not None:
            self.store.logout(login.token)
            log.info("console: %s logged out", login.user)
            for page in [p for p in self.pages if p.login is login]:
                await page.ws.close(code=4001, message=b"logged out")
        response = web.json_response({"v": schema.VERSION, "ok": True})
        response.del_cookie(COOKIE, path="/")
        return response

    async def _me(self, request: web.Request) -> web.Response:
        login = self._login_of(request)
        if login is None:
            return web.json_response(error_reply(E_LOGIN, "not logged in"), status=401)
        self.store.touch(login, self.clock())
        return web.json_response(self._who(login))

    # -- the machine's samples ----------------------------------------------------------------

    def _on_sample(self, kind: str, raw: str) -> None:
        """From a Zenoh thread: handed to the loop."""
        if self.loop is not None:
            self.loop.call_soon_threadsafe(self._deliver, kind, raw)

    def _deliver(self, kind: str, raw: str) -> None:
        if kind == "state":
            text = f'{{"t":"state","data":{raw}}}'
            for page in self.pages:
                page.state = text
                page.wake.set()
        else:
            text = f'{{"t":"event","data":{raw}}}'
            self.events.append(raw)
            for page in self.pages:
                page.events.append(text)
                page.wake.set()

    # -- the page's websocket -----------------------------------------------------------------

    async def _socket(self, request: web.Request) -> web.StreamResponse:
        login = self._login_of(request)
        if login is None:
            return web.json_response(error_reply(E_LOGIN, "not logged in"), status=401)
        if not self._same_origin(request):
            return web.json_response(error_reply(E_LOGIN, "a page of another site refused"), status=403)
        ws = web.WebSocketResponse(max_msg_size=MAX_MESSAGE_BYTES, heartbeat=None)
        await ws.prepare(request)
        page = _Page(ws, login)
        self.store.page_opened(login, self.clock())
        self.pages.add(page)
        log.info("console: a page of %s opened from %s", login.user, request.remote)
        tasks = []
        try:
            if self.config is None:
                reply = await asyncio.get_running_loop().run_in_executor(None, self.link.query, "config", None)
                if reply.get("ok"):
                    self.config = reply["data"]
            await ws.send_json({"t": "hello", **self._who(login), "config": self.config,
                                "events": [json.loads(e) for e in self.events]})
            # an operator's presence begins with the page's `ready` (it has taken in the
            # product model and drawn it once): loading it held a page's main thread past the
            # page timeout on a busy computer, and a live page lost its deadman at once
            tasks = [asyncio.create_task(self._sender(page), name="console-page-sender"),
                     asyncio.create_task(self._pinger(page), name="console-page-pinger")]
            async for msg in ws:
                if msg.type != WSMsgType.TEXT:
                    continue
                await self._on_message(page, msg.data)
        finally:
            self._end_presence(page)
            tasks += list(page.answers)
            for task in reversed(tasks):
                task.cancel()
            for task in reversed(tasks):
                try:
                    await task
                except (asyncio.CancelledError, ConnectionError):
                    pass
            self.pages.discard(page)
            self.store.page_closed(login, self.clock())
            log.info("console: a page of %s closed", login.user)
        return ws

    def _new_presence(self, page: _Page) -> None:
        loop = asyncio.get_running_loop()
        made = []

        def lost(reason: str) -> None:
            loop.call_soon_threadsafe(self._presence_lost, page, made[0], reason)

        page.presence = self.link.presence(page.login.operator_id, lost)
        made.append(page.presence)
        page.presence.start()
        log.info("console: %s holds session %s", page.login.operator_id, page.presence.session_id)

    def _presence_note(self, page: _Page, why: str = "") -> dict[str, Any] | None:
        if page.presence is None:
            return None
        return {"live": page.presence.live, "session_id": page.presence.session_id, "why": why}

    def _presence_lost(self, page: _Page, presence, reason: str) -> None:
        log.warning("console: %s's session %s dropped: %s (the machine holds)", page.login.operator_id, presence.session_id, reason)
        if page.presence is presence and not page.ws.closed:
            page.events.append(json.dumps({"t": "presence", **self._presence_note(page, reason)}))
            page.wake.set()

    def _end_presence(self, page: _Page) -> None:
        if page.presence is not None:
            self.link.forget(page.presence)

    async def _sender(self, page: _Page) -> None:
        while not page.ws.closed:
            await page.wake.wait()
            page.wake.clear()
            while page.events:
                await page.ws.send_str(page.events.popleft())
            if page.state is not None:
                text, page.state = page.state, None
                await page.ws.send_str(text)

    async def _pinger(self, page: _Page) -> None:
        seq = 0
        while not page.ws.closed:
            if self.store.get(page.login.token, self.clock()) is None:
                await page.ws.send_json({"t": "expired", "message": "the login expired: log in again"})
                await page.ws.close(code=4001, message=b"login expired")
                return
            await page.ws.send_json({"t": "ping", "seq": seq})
            seq += 1
            await asyncio.sleep(PAGE_PING_S)

    async def _on_message(self, page: _Page, text: str) -> None:
        try:
            msg = json.loads(text)
            kind = msg["t"]
        except (ValueError, KeyError, TypeError):
            return
        if kind == "pong":
            if page.presence is not None:
                if page.presence.live:
                    page.presence.beat()
                else:  # the page is back after a silence: a new session; the machine still holds
                    self._end_presence(page)
                    self._new_presence(page)
                    await page.ws.send_json({"t": "presence", **self._presence_note(
                        page, "a new session after the page's silence: enable, then resume")})
            return
        if kind == "ready":
            if page.login.may_command and page.presence is None:  # from here on the page must answer the pings
                self._new_presence(page)
                await page.ws.send_json({"t": "presence", **self._presence_note(page)})
            return
        if kind in ("cmd", "query"):
            # answered beside the reading of the socket: a planning verb's reply takes a tick
            # or two, longer on a busy computer, and the page's beats must be read meanwhile
            task = asyncio.create_task(self._answer(page, kind, msg), name=f"console-page-{kind}")
            page.answers.add(task)
            task.add_done_callback(page.answers.discard)

    async def _answer(self, page: _Page, kind: str, msg: dict[str, Any]) -> None:
        if kind == "cmd":
            reply = await self._command(page, msg.get("verb"), msg.get("args") or {})
            text = {"t": "reply", "id": msg.get("id"), "verb": msg.get("verb"), "reply": reply}
        else:
            name = msg.get("name")
            if name not in QUERIES:
                reply = error_reply(schema.E_UNKNOWN_QUERY, f"query {name!r}: not one of {', '.join(QUERIES)}")
            else:
                params = msg.get("params") if isinstance(msg.get("params"), dict) else None
                reply = await asyncio.get_running_loop().run_in_executor(None, self.link.query, name, params)
            text = {"t": "query", "id": msg.get("id"), "name": name, "reply": reply}
        if not page.ws.closed:
            await page.ws.send_json(text)

    async def _command(self, page: _Page, verb: Any, args: Any) -> dict[str, Any]:
        login = page.login
        self.store.touch(login, self.clock())
        if not login.may_command:
            return error_reply(E_VIEWER, f"{verb}: {login.user} is a viewer: a viewer commands nothing")
        if verb not in VERBS:
            return error_reply(schema.E_UNKNOWN_VERB, f"{verb!r}: not a verb of the operator interface")
        if not isinstance(args, dict):
            return error_reply(schema.E_INVALID, f"{verb}: the arguments must be an object")
        if verb == "enable" and page.presence is not None:
            args = {**args, "session": page.presence.session_id}
        reply = await asyncio.get_running_loop().run_in_executor(None, self.link.command, login.operator_id, verb, args)
        err = reply.get("error") or {}
        log.info("console: %s %s: %s", login.operator_id, verb, "ok" if reply.get("ok") else f"{err.get('code')} {err.get('message')}")
        return reply


def tls_context(certificate: str, key: str) -> ssl.SSLContext:
    """The HTTPS context of the console's certificate and key (TLS 1.2 at least)."""
    context = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
    context.minimum_version = ssl.TLSVersion.TLSv1_2
    context.load_cert_chain(certificate, key)
    return context
