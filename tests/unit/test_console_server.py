"""The console's web server (daemon.operator.console.server) over a fake machine link: the
login and its cookie, what a viewer and an operator may do over the page's websocket, the
presence an operator's page holds, sessions that expire on injected time, nothing secret in a
URL or a log line, and every file of the page served from the package with nothing from
elsewhere."""

from __future__ import annotations

import asyncio
import logging
import re
import shutil
import threading

import pytest
import pytest_asyncio
from aiohttp.test_utils import TestClient, TestServer

from daemon.operator.console.auth import SessionStore, credentials_from_string, hash_password
from daemon.operator.console.server import COOKIE, STATIC_FILES, Console, _static

FAST = 2**10
PASSWORDS = {"alice": "alice secret", "guest": "guest secret"}


class FakePresence:
    def __init__(self, operator_id: str, n: int):
        self.operator_id = operator_id
        self.session_id = f"console-test{n}"
        self.live = False
        self.beats = 0
        self.closed = False

    def start(self):
        self.live = True

    def beat(self):
        self.beats += 1

    def close(self):
        self.live = False
        self.closed = True


class FakeLink:
    """The MachineLink's methods, recording what the console asked of the machine."""

    def __init__(self):
        self.commands: list[tuple[str, str, dict]] = []
        self.presences: list[FakePresence] = []
        self.release = threading.Event()  # a command's reply waits for it
        self.release.set()

    def listen(self, fn):
        self.listener = fn

    def query(self, name, params):
        return {"v": 1, "ok": True, "query": name, "data": {"asked": name, "params": params}}

    def command(self, operator_id, verb, args):
        self.commands.append((operator_id, verb, args))
        assert self.release.wait(5.0)
        return {"v": 1, "ok": True, "verb": verb, "note": "done"}

    def presence(self, operator_id, on_lost):
        p = FakePresence(operator_id, len(self.presences))
        p.on_lost = on_lost
        self.presences.append(p)
        return p

    def forget(self, presence):
        presence.close()


@pytest.fixture
def now():
    return [1000.0]


@pytest.fixture
def link():
    return FakeLink()


@pytest_asyncio.fixture
async def client(link, now):
    users = credentials_from_string(
        f'[users.alice]\nrole = "operator"\noperator_id = "alice-op"\npassword = "{hash_password(PASSWORDS["alice"], n=FAST)}"\n'
        f'[users.guest]\nrole = "viewer"\npassword = "{hash_password(PASSWORDS["guest"], n=FAST)}"\n')
    console = Console(link, SessionStore(users, idle_s=900.0, max_s=3600.0), "ex01", clock=lambda: now[0])
    async with TestClient(TestServer(console.app(), host="127.0.0.1")) as c:
        yield c


async def login(client, user):
    r = await client.post("/api/login", json={"user": user, "password": PASSWORDS[user]})
    assert r.status == 200, await r.text()
    return r


async def hello(ws) -> dict:
    """The hello; then the page says it is ready, as it does once it has taken in the product
    model (an operator's presence begins with it)."""
    first = await ws.receive_json(timeout=5)
    assert first["t"] == "hello", first
    await ws.send_json({"t": "ready"})
    return first


async def receive(ws, kind: str) -> dict:
    while True:
        msg = await ws.receive_json(timeout=5)
        if msg["t"] == kind:
            return msg


@pytest.mark.asyncio
async def test_login_sets_an_httponly_cookie_and_logs_no_secret(client, caplog):
    caplog.set_level(logging.DEBUG)
    r = await login(client, "alice")
    body = await r.json()
    assert (body["user"], body["role"], body["operator_id"]) == ("alice", "operator", "alice-op")
    cookie = r.headers["Set-Cookie"]
    token = r.cookies[COOKIE].value
    assert "HttpOnly" in cookie and "SameSite=Strict" in cookie and "Path=/" in cookie
    assert token not in await r.text()  # only in the cookie
    me = await client.get("/api/me")
    assert me.status == 200 and (await me.json())["user"] == "alice"
    await client.post("/api/login", json={"user": "alice", "password": "not it"})
    logged = caplog.text
    assert "alice logged in" in logged and "login refused for user 'alice'" in logged
    assert token not in logged and PASSWORDS["alice"] not in logged and "not it" not in logged


@pytest.mark.asyncio
async def test_a_wrong_password_is_refused_and_gives_no_cookie(client):
    r = await client.post("/api/login", json={"user": "alice", "password": "guest secret"})
    assert r.status == 401 and COOKIE not in r.cookies
    assert (await r.json())["error"] == {"code": "E_LOGIN", "message": "wrong user name or password"}
    assert (await client.get("/api/me")).status == 401
    bad = await client.post("/api/login", data="user=alice&password=x")
    assert bad.status == 400


@pytest.mark.asyncio
async def test_the_websocket_needs_a_login_and_the_consoles_own_origin(client):
    r = await client.get("/ws")
    assert r.status == 401
    await login(client, "guest")
    r = await client.get("/ws", headers={"Origin": "http://evil.example"})
    assert r.status == 403
    r = await client.post("/api/login", json={"user": "guest", "password": PASSWORDS["guest"]},
                          headers={"Origin": "http://evil.example"})
    assert r.status == 403


@pytest.mark.asyncio
async def test_a_viewer_sees_but_commands_nothing(client, link):
    await login(client, "guest")
    async with client.ws_connect("/ws") as ws:
        first = await hello(ws)
        assert first["role"] == "viewer" and first["config"] == {"asked": "config", "params": None}
        for verb in ("enable", "estop", "start"):
            await ws.send_json({"t": "cmd", "id": 7, "verb": verb, "args": {}})
            reply = await receive(ws, "reply")
            assert reply["id"] == 7 and reply["reply"]["ok"] is False
            assert reply["reply"]["error"]["code"] == "E_VIEWER", reply
        await ws.send_json({"t": "query", "id": 8, "name": "terrain", "params": {"step": 2}})
        answer = await receive(ws, "query")
        assert answer["reply"]["data"] == {"asked": "terrain", "params": {"step": 2}}
    assert link.commands == [] and link.presences == []  # the machine heard nothing of the viewer


@pytest.mark.asyncio
async def test_an_operators_page_holds_a_presence_while_open_and_enable_names_it(client, link):
    await login(client, "alice")
    async with client.ws_connect("/ws") as ws:
        await hello(ws)
        presence = await receive(ws, "presence")
        held = link.presences[0]
        assert presence["live"] is True and presence["session_id"] == held.session_id and held.operator_id == "alice-op"
        ping = await receive(ws, "ping")
        await ws.send_json({"t": "pong", "seq": ping["seq"]})
        await ws.send_json({"t": "cmd", "id": 1, "verb": "enable", "args": {"takeover": True}})
        assert (await receive(ws, "reply"))["reply"]["ok"] is True
        await ws.send_json({"t": "cmd", "id": 2, "verb": "fly", "args": {}})
        assert (await receive(ws, "reply"))["reply"]["error"]["code"] == "E_UNKNOWN_VERB"
        assert held.beats >= 1 and not held.closed
    assert link.commands == [("alice-op", "enable", {"takeover": True, "session": held.session_id})]
    for _ in range(100):  # the server's side of the closed socket ends on the loop
        if held.closed:
            break
        await asyncio.sleep(0.01)
    assert held.closed, "the page closed: its token must go"


@pytest.mark.asyncio
async def test_an_operators_presence_begins_when_the_page_is_ready_and_only_once(client, link):
    """Loading the product model holds a page's main thread; the presence (the deadman) waits
    for the page's `ready`, so a page still loading is never taken for a frozen one. Pongs
    before it change nothing; a second `ready` makes no second session."""
    await login(client, "alice")
    async with client.ws_connect("/ws") as ws:
        assert (await ws.receive_json(timeout=5))["t"] == "hello"
        ping = await receive(ws, "ping")
        await ws.send_json({"t": "pong", "seq": ping["seq"]})
        await receive(ws, "ping")
        assert link.presences == []
        await ws.send_json({"t": "ready"})
        presence = await receive(ws, "presence")
        assert presence["live"] is True and len(link.presences) == 1
        await ws.send_json({"t": "ready"})
        await ws.send_json({"t": "pong", "seq": 5})
        for _ in range(50):
            if link.presences[0].beats >= 1:
                break
            await asyncio.sleep(0.01)
        assert len(link.presences) == 1 and link.presences[0].beats >= 1


@pytest.mark.asyncio
async def test_an_operator_loads_a_survey_and_asks_for_and_confirms_the_finishing(client, link):
    """The verbs after the excavation (docs/console.md): the page's buttons send them as the
    operator interface takes them, and every verb the console passes on is one of the
    interface's own (docs/operator-api.md)."""
    from daemon.operator import schema
    from daemon.operator.console.server import VERBS

    assert set(VERBS) <= set(schema.VERBS)
    await login(client, "alice")
    async with client.ws_connect("/ws") as ws:
        await hello(ws)
        for i, (verb, args) in enumerate([("load_survey", {"file": "drone-0412.las"}), ("finish", {}),
                                          ("finish", {"confirm": True})]):
            await ws.send_json({"t": "cmd", "id": 10 + i, "verb": verb, "args": args})
            reply = await receive(ws, "reply")
            assert reply["id"] == 10 + i and reply["reply"]["ok"] is True, reply
    assert [(v, a) for _, v, a in link.commands] == [("load_survey", {"file": "drone-0412.las"}), ("finish", {}),
                                                       ("finish", {"confirm": True})]
    script, html = _static("app.js").decode("utf-8"), _static("index.html").decode("utf-8")
    for button, call in (("c-load-survey", 'command("load_survey", {file})'), ("c-finish-ask", 'command("finish")'),
                         ("c-finish", 'command("finish", {confirm: true})')):
        assert f'id="{button}"' in html and f'$("{button}").onclick' in script and call in script, button


@pytest.mark.asyncio
async def test_the_pages_beats_are_read_while_a_command_waits_for_its_reply(client, link):
    await login(client, "alice")
    async with client.ws_connect("/ws") as ws:
        await hello(ws)
        await receive(ws, "presence")
        held = link.presences[0]
        link.release.clear()  # select_pattern's plan takes long
        await ws.send_json({"t": "cmd", "id": 3, "verb": "select_pattern", "args": {"mode": "trench"}})
        for seq in range(3):
            await ws.send_json({"t": "pong", "seq": seq})
        for _ in range(200):
            if held.beats >= 3:
                break
            await asyncio.sleep(0.01)
        assert held.beats >= 3, "the beats waited behind the command"
        link.release.set()
        reply = await receive(ws, "reply")
        assert reply["id"] == 3 and reply["reply"]["ok"] is True


@pytest.mark.asyncio
async def test_a_page_silent_too_long_is_told_and_gets_a_new_session_when_it_answers_again(client, link):
    await login(client, "alice")
    async with client.ws_connect("/ws") as ws:
        await hello(ws)
        await receive(ws, "presence")
        first = link.presences[0]
        first.live = False  # as PagePresence drops itself: token undeclared, then on_lost from its thread
        threading.Thread(target=first.on_lost, args=("the page has not answered for 0.31 s",)).start()
        told = await receive(ws, "presence")
        assert told["live"] is False and told["session_id"] == first.session_id and "0.31 s" in told["why"]
        await ws.send_json({"t": "pong", "seq": 1})
        again = await receive(ws, "presence")
        second = link.presences[1]
        assert first.closed and second.live and again["live"] is True and again["session_id"] == second.session_id
        assert "a new session" in again["why"] and second.session_id != first.session_id
        first.on_lost("late")  # a late word of the old session changes nothing: no presence message
        await ws.send_json({"t": "cmd", "id": 9, "verb": "enable", "args": {}})
        while (msg := await ws.receive_json(timeout=5))["t"] != "reply":
            assert msg["t"] == "ping", msg
        assert msg["reply"]["ok"] is True and link.commands[-1][2]["session"] == second.session_id


@pytest.mark.asyncio
async def test_the_machines_samples_reach_the_page_as_sent(client, link):
    await login(client, "guest")
    async with client.ws_connect("/ws") as ws:
        await hello(ws)
        link.listener("state", '{"v": 1, "seq": 5, "lifecycle": "READY"}')
        link.listener("event", '{"v": 1, "kind": "phase", "phase": "excavate"}')
        assert (await receive(ws, "event"))["data"]["phase"] == "excavate"
        assert (await receive(ws, "state"))["data"]["lifecycle"] == "READY"


@pytest.mark.asyncio
async def test_an_expired_login_closes_the_page(client, now):
    await login(client, "alice")
    async with client.ws_connect("/ws") as ws:
        await hello(ws)
        now[0] += 3600.0  # the session's maximum age
        msg = await receive(ws, "expired")
        assert "log in again" in msg["message"]
    assert (await client.get("/api/me")).status == 401


@pytest.mark.asyncio
async def test_the_page_is_served_from_the_package_with_nothing_from_elsewhere(client):
    r = await client.get("/")
    assert r.status == 200 and "default-src 'self'" in r.headers["Content-Security-Policy"]
    html = await r.text()
    for name in STATIC_FILES:
        text = _static(name).decode("utf-8")
        assert not re.search(r"(https?:)?//[a-z0-9.-]+\.[a-z]{2,}", text, re.I), f"{name} names another site"
        if name != "index.html":
            assert f"/static/{name}" in html, name
            assert (await client.get(f"/static/{name}")).status == 200
    assert (await client.get("/static/../server.py")).status == 404
    assert (await client.get("/static/auth.py")).status == 404


@pytest.mark.asyncio
async def test_over_tls_the_console_serves_https_only_and_its_cookie_is_secure(link, now, tmp_path):
    import ssl
    import subprocess

    import aiohttp
    from aiohttp import web

    from daemon.operator.console.server import tls_context

    if shutil.which("openssl") is None:
        pytest.skip("no openssl to make a test certificate")
    cert, key = tmp_path / "console.pem", tmp_path / "console-key.pem"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-days", "2",
                    "-subj", "/CN=localhost", "-addext", "subjectAltName=IP:127.0.0.1", "-keyout", str(key), "-out", str(cert)],
                   check=True, capture_output=True)
    users = credentials_from_string(f'[users.alice]\nrole = "operator"\noperator_id = "alice-op"\n'
                                    f'password = "{hash_password(PASSWORDS["alice"], n=FAST)}"\n')
    console = Console(link, SessionStore(users, idle_s=900.0, max_s=3600.0), "ex01", tls=True, clock=lambda: now[0])
    runner = web.AppRunner(console.app(), access_log=None)
    await runner.setup()
    try:
        site = web.TCPSite(runner, "127.0.0.1", 0, ssl_context=tls_context(str(cert), str(key)))
        await site.start()
        port = runner.addresses[0][1]
        trust = ssl.create_default_context(cafile=str(cert))
        async with aiohttp.ClientSession() as http:
            r = await http.post(f"https://127.0.0.1:{port}/api/login", json={"user": "alice", "password": PASSWORDS["alice"]}, ssl=trust)
            assert r.status == 200
            assert "Secure" in r.headers["Set-Cookie"] and "HttpOnly" in r.headers["Set-Cookie"]
            with pytest.raises(aiohttp.ClientError):
                await http.get(f"http://127.0.0.1:{port}/")  # no plain HTTP beside it
    finally:
        await runner.cleanup()
