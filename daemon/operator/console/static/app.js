"use strict";
// The console page: the login, the websocket to the console server (whose pings the page
// answers: while it does, an operator's page holds the deadman), the machine's state and
// events, the commands and their replies, the status panel, and the three views.

const S = {
  login: null, ws: null, config: null, geometry: null, limits: null, state: null,
  design: null, terrainAbs: null, terrainRel: null, records: null,
  passTrails: {}, tipTrail: [], leftAt: [], nextStart: null, startReply: null,
  pick: null, presence: null, lastServerMs: 0, lastStateMs: 0, nextId: 1, pending: new Map(),
  view: "plan", terrainRevision: null, closedByUs: false,
  modelLeft: 0, readySent: false,  // the product model's replies still awaited; `ready` sent on this socket
};
const $ = id => document.getElementById(id);
const views = {};
const SILENT_MS = 300;  // no word from the console server for this long: the link is lost
const MACHINE_SILENT_MS = 1000;  // no state from the machine (20 Hz) for this long: said in the banner

function fmt(v, d, unit) { return (v === null || v === undefined || !Number.isFinite(v)) ? "-" : `${v.toFixed(d)}${unit || ""}`; }
function clock(unix_s) { return unix_s ? new Date(unix_s * 1000).toLocaleTimeString([], {hour12: false}) : new Date().toLocaleTimeString([], {hour12: false}); }
function addLine(list, text, cls) {
  const li = document.createElement("li"); li.textContent = text; if (cls) li.className = cls;
  list.prepend(li); while (list.children.length > 200) list.lastChild.remove();
}

// ---- login ---------------------------------------------------------------------------------------

async function api(path, body) {
  const r = await fetch(path, {method: body ? "POST" : "GET", headers: body ? {"Content-Type": "application/json"} : {},
                               body: body ? JSON.stringify(body) : undefined, credentials: "same-origin"});
  let data = null; try { data = await r.json(); } catch (e) { data = null; }
  return {status: r.status, data};
}

async function checkLogin() {
  const r = await api("/api/me");
  if (r.status === 200) { loggedIn(r.data); return true; }
  showLogin("");
  return false;
}

function showLogin(message) {
  S.login = null; $("login").hidden = false; $("l-message").textContent = message; $("logout").hidden = true;
  $("commands").disabled = true; $("estop").disabled = true; $("who").textContent = "";
  $("l-user").focus();
}

function loggedIn(who) {
  S.login = who; $("login").hidden = true; $("logout").hidden = false;
  $("who").textContent = `${who.user} (${who.role}${who.operator_id ? ", operator " + who.operator_id : ""})`;
  const operator = who.role === "operator";
  $("commands").disabled = !operator; $("estop").disabled = !operator;
  $("estop").title = operator ? "latched e-stop: every valve Blocks (reset to clear)" : "a viewer commands nothing";
  connect();
}

$("loginform").addEventListener("submit", async ev => {
  ev.preventDefault();
  const user = $("l-user").value, password = $("l-password").value;
  $("l-password").value = "";
  const r = await api("/api/login", {user, password});
  if (r.status === 200) loggedIn(r.data);
  else showLogin((r.data && r.data.error && `${r.data.error.code}: ${r.data.error.message}`) || `login failed (${r.status})`);
});

$("logout").addEventListener("click", async () => {
  S.closedByUs = true; if (S.ws) S.ws.close();
  await api("/api/logout", {});
  showLogin("logged out");
});

// ---- the websocket ------------------------------------------------------------------------------

function connect() {
  if (S.ws && S.ws.readyState <= 1) return;
  S.closedByUs = false; S.readySent = false;
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  S.ws = ws;
  ws.onmessage = ev => {
    S.lastServerMs = performance.now();
    const msg = JSON.parse(ev.data);
    if (msg.t === "ping") { ws.send(JSON.stringify({t: "pong", seq: msg.seq})); return; }
    onMessage(msg);
  };
  ws.onopen = () => { S.lastServerMs = performance.now(); health(); };
  ws.onclose = () => {
    S.presence = null; health();
    if (S.closedByUs || !S.login) return;
    setTimeout(async () => { if (S.login && await checkLogin()) connect(); }, 1000);
  };
}

function send(msg) {
  if (!S.ws || S.ws.readyState !== 1) return false;
  S.ws.send(JSON.stringify(msg)); return true;
}

function command(verb, args, then) {
  const id = S.nextId++;
  S.pending.set(id, {verb, then});
  if (!send({t: "cmd", id, verb, args: args || {}})) {
    S.pending.delete(id);
    addLine($("replies"), `${clock()} ${verb}: not sent: no connection to the console`, "err");
    return;
  }
  addLine($("replies"), `${clock()} ${verb} ${args && Object.keys(args).length ? JSON.stringify(args) : ""} ...`);
}

function query(name, params, then, model) {
  const id = S.nextId++; S.pending.set(id, {query: name, then, model}); send({t: "query", id, name, params: params || null});
}

function onMessage(msg) {
  if (msg.t === "hello") {
    S.config = msg.config;
    if (msg.config) { S.geometry = msg.config.machine.geometry; S.limits = msg.config.limits; setupControls(msg.config); }
    $("machine").textContent = `machine ${msg.machine_id}`;
    for (const ev of msg.events || []) onEvent(ev, true);
    loadProductModel();
    health();
  } else if (msg.t === "state") onState(msg.data);
  else if (msg.t === "event") onEvent(msg.data, false);
  else if (msg.t === "presence") {
    S.presence = msg; health();
    addLine($("events"), `${clock()} deadman: ${msg.live ? "this page holds session " + msg.session_id : "LOST"}${msg.why ? " (" + msg.why + ")" : ""}`, msg.live ? "" : "alarm");
  } else if (msg.t === "reply") {
    const p = S.pending.get(msg.id); S.pending.delete(msg.id);
    const r = msg.reply, ok = r && r.ok;
    const text = ok ? `${msg.verb}: ok${r.note ? " - " + r.note : ""}${r.result ? " " + JSON.stringify(r.result) : ""}`
                    : `${msg.verb}: ${r.error.code}${r.error.cycle_code ? "/" + r.error.cycle_code : ""} - ${r.error.message}`;
    addLine($("replies"), `${clock()} ${text}`, ok ? "ok" : "err");
    if (p && p.then) p.then(r);
  } else if (msg.t === "query") {
    const p = S.pending.get(msg.id); S.pending.delete(msg.id);
    if (!msg.reply.ok) addLine($("events"), `${clock()} query ${msg.name}: ${msg.reply.error.code} ${msg.reply.error.message}`, "alarm");
    else if (p && p.then) p.then(msg.reply.data);
    if (p && p.model && --S.modelLeft === 0) scheduleDraw();  // taken in (or refused): ready after the next draw
  } else if (msg.t === "expired") showLogin(msg.message);
}

// ---- the machine's data ---------------------------------------------------------------------------

// An operator's page says `ready` once it has taken in the design and the terrain and drawn
// them: the console begins the page's presence (the deadman) then, as taking them in held the
// main thread past the console's page timeout on a busy computer.
function loadProductModel() {
  S.modelLeft = 3;
  query("design", {}, d => { const t = d.tin; S.design = {...d, pts: unpack(t.points_xyh).data, tri: unpack(t.triangles).data}; scheduleDraw(); }, true);
  loadTerrain(true);
  loadRecords();
}
function loadTerrain(model) {
  query("terrain", {step: 2}, d => { S.terrainAbs = grid(d.sample); S.terrainRevision = d.revision; scheduleDraw(); }, model);
  query("terrain", {step: 2, relative: true}, d => {
    const g = grid(d.sample);
    S.deepest = S.deepest || g.most;  // the cut map's scale: the soil above the design when the page opened
    g.most = S.deepest;
    S.terrainRel = g; scheduleDraw();
  }, model);
}
function sayReady() {
  if (S.readySent || S.modelLeft !== 0 || !S.login || S.login.role !== "operator") return;
  S.readySent = send({t: "ready"});
}
function loadRecords() { query("records", {}, d => { S.records = d; status(); }); }

function onState(st) {
  const prev = S.state; S.state = st; S.lastStateMs = performance.now();
  const tb = st.tip_body, ts = st.tip_site, cyc = st.cycle;
  if (tb && Number.isFinite(tb.x_m)) {
    S.tipTrail.push([st.t_s, tb.x_m, tb.z_m]);
    while (S.tipTrail.length && st.t_s - S.tipTrail[0][0] > 15) S.tipTrail.shift();
  }
  if (cyc && cyc.phase === "excavate" && ts && Number.isFinite(ts.x_m)) {
    const n = cyc.cycle || 1, pts = S.passTrails[n] || (S.passTrails[n] = []), last = pts[pts.length - 1];
    if (!last || Math.hypot(ts.x_m - last[0], ts.y_m - last[1]) > 0.05) pts.push([ts.x_m, ts.y_m]);
  }
  if (!prev || prev.lifecycle !== st.lifecycle) health();
  status();
  scheduleDraw();
}

function onEvent(ev, old) {
  const k = ev.kind, t = clock(ev.stamp_unix_s);
  const data = Object.entries(ev).filter(([key]) => !["v", "machine", "kind", "stamp_unix_s", "t_s"].includes(key))
                                  .map(([key, v]) => `${key}=${typeof v === "object" ? JSON.stringify(v) : v}`).join(" ");
  const alarm = ["alarm", "deadman", "cycle_aborted", "stalled", "plan_late"].includes(k) || (k === "lifecycle" && ["HOLD", "FAULT", "ESTOP"].includes(ev.to));
  addLine($("events"), `${t} ${k} ${data}`.slice(0, 400), alarm ? "alarm" : "");
  if (k === "job_done") S.leftAt = ev.left_at || [];
  if ((k === "pattern_selected" || k === "pass_moved") && S.state && S.geometry) {
    const m = machinePose(S.state, S.geometry), swing = k === "pattern_selected" ? ev.dig_swing_rad : null;
    const az = swing === null || swing === undefined ? m.az : m.heading - swing, r = S.geometry.boom_foot_forward_m + ev.start_x_m;
    S.nextStart = {x: m.x + r * Math.cos(az), y: m.y + r * Math.sin(az), label: "pass start"};
  }
  if (!old && (k === "pass_done" || k === "cycle_completed")) { loadTerrain(); loadRecords(); }
  scheduleDraw();
}

// ---- the status panel ---------------------------------------------------------------------------

function status() {
  const st = S.state; if (!st) return;
  const c = st.cycle || {}, op = st.operator || {}, g = st.gnss || {};
  $("s-lifecycle").textContent = st.lifecycle || "-";
  $("s-phase").textContent = `${c.phase_number ? c.phase_number + " " : ""}${st.phase || "-"}${c.stalled ? " STALLED" : ""}${c.planning ? " (planning " + c.planning + ")" : ""}`;
  $("s-cycle").textContent = `${c.cycle ?? "-"} (${c.cycles_completed ?? 0} done, ${c.passes ?? 0} passes)`;
  $("s-loads").textContent = `${c.loads ?? "-"}`;
  $("s-moved").textContent = fmt(c.moved_m3, 2, " m3");
  $("s-remaining").textContent = fmt(c.remaining_m3, 2, " m3");
  const depth = c.current_depth_m ?? c.depth_m;
  $("s-depth").textContent = fmt(depth, 2, " m");
  if (Number.isFinite(depth) && document.activeElement !== $("c-depth") && performance.now() - depthTouchedMs > 2000) {
    $("c-depth").value = depth; $("c-depth-v").textContent = `${depth.toFixed(2)} m`;  // the slider follows the depth in force
  }
  $("s-controller").textContent = op.controller || "nobody";
  $("s-gnss").textContent = `${g.fix || "-"}${g.design_ok === false ? " (design not trusted)" : ""}`;
  $("s-hold").textContent = op.estop ? `E-STOP: ${op.estop_reason}` : (op.hold ? `HOLD: ${op.hold_reason}` : "no");
  $("s-alarm").textContent = st.alarm || ((st.faults || []).length ? st.faults.join("; ") : "none");
  const rec = S.records, passes = rec && rec.passes;
  let rate = null;
  if (passes && passes.length >= 2) {  // the cut after the first pass over the time from its end to the last's: whole cycles
    const t0 = passes[0].t_end_s, t1 = passes[passes.length - 1].t_end_s;
    const cut = passes.slice(1).reduce((a, p) => a + p.cut_m3, 0);
    if (t1 > t0) rate = cut / (t1 - t0) * 3600;
  }
  $("s-rate").textContent = rate === null ? "-" : `${rate.toFixed(0)} m3/h (as-built record, ${rec.passes_total} passes)`;
  const moved = c.moved_m3 || 0, rem = c.remaining_m3;
  const share = Number.isFinite(rem) && moved + rem > 0 ? moved / (moved + rem) : 0;
  $("bar").style.width = `${(100 * share).toFixed(1)}%`;
  $("bartext").textContent = Number.isFinite(rem) ? `job ${(100 * share).toFixed(0)} %: ${moved.toFixed(2)} of ${(moved + rem).toFixed(2)} m3` : "no pattern selected";
}

function health() {
  const now = performance.now(), open = S.ws && S.ws.readyState === 1, fresh = open && now - S.lastServerMs < SILENT_MS;
  const link = $("link"), dm = $("deadman"), banner = $("banner");
  link.className = `pill ${fresh ? "ok" : "bad"}`;
  link.textContent = fresh ? "connected" : (open ? "console silent" : "not connected");
  const age = S.lastStateMs ? now - S.lastStateMs : Infinity;
  $("s-health").textContent = `${fresh ? "console connected" : "console NOT connected"}; machine state ${Number.isFinite(age) ? (age / 1000).toFixed(1) + " s old" : "none yet"}`;
  const operator = S.login && S.login.role === "operator";
  let lost = null;
  if (!S.login) lost = null;  // the login form is up
  else if (!fresh) lost = operator ? "connection to the console lost: the machine holds (HOLD)" : "connection to the console lost";
  else if (operator && (!S.presence || !S.presence.live)) lost = `deadman lost${S.presence && S.presence.why ? ": " + S.presence.why : ""}: the machine holds`;
  if (!operator) { dm.className = "pill warn"; dm.textContent = "viewer: no deadman"; }
  else if (lost) { dm.className = "pill bad"; dm.textContent = "NO DEADMAN"; }
  else {
    const ctl = S.state && S.state.operator && S.state.operator.controller === S.login.operator_id;
    dm.className = "pill ok"; dm.textContent = ctl ? "deadman held (in control)" : "deadman held";
  }
  const st = S.state, held = st && st.lifecycle === "HOLD" && st.operator && st.operator.hold_reason;
  const mute = fresh && S.lastStateMs && age > MACHINE_SILENT_MS ? `no telemetry from the machine for ${(age / 1000).toFixed(1)} s` : null;
  const text = lost || mute || (st && st.lifecycle === "ESTOP" ? `E-STOP latched: ${st.operator.estop_reason || ""} (reset, then enable)` : (held ? `HOLD: ${st.operator.hold_reason}` : ""));
  banner.hidden = !text; banner.textContent = text;
}
setInterval(health, 50);

// ---- the commands --------------------------------------------------------------------------------

function setupControls(config) {
  const mode = $("c-mode"), soil = $("c-soil");
  if (!mode.options.length) {
    for (const m of config.modes.filter(m => m !== "loading")) mode.add(new Option(m, m, m === "trench", m === "trench"));
    for (const s of config.soil_classes) soil.add(new Option(s, s, s === "relatively-easy", s === "relatively-easy"));
  }
  $("c-depth").max = Math.min(3, config.limits.max_depth_m);
}

function pickMode(which) {
  S.pick = S.pick === which ? null : which;
  $("c-pick-start").classList.toggle("armed", S.pick === "start");
  $("c-pick-truck").classList.toggle("armed", S.pick === "truck");
  $("hint").textContent = S.pick === "start" ? "click the start point on the plan" : (S.pick === "truck" ? "click the truck bed's centre on the plan" : "");
  if (S.pick) showView("plan");
}

$("c-enable").onclick = () => command("enable", $("c-takeover").checked ? {takeover: true} : {});
$("c-disable").onclick = () => command("disable");
$("c-reset").onclick = () => command("reset");
$("c-start").onclick = () => command("start");
$("c-pause").onclick = () => command("pause");
$("c-resume").onclick = () => command("resume");
$("c-end-pass").onclick = () => command("end_pass");
$("c-stop").onclick = () => command("stop");
$("c-load-survey").onclick = () => { const file = $("c-survey").value.trim(); if (file) command("load_survey", {file}); };
$("c-finish-ask").onclick = () => command("finish");
$("c-finish").onclick = () => command("finish", {confirm: true});
$("c-pick-start").onclick = () => pickMode("start");
$("c-pick-truck").onclick = () => pickMode("truck");
$("estop").onclick = () => command("estop", {reason: `e-stop button of the console (${S.login ? S.login.user : "?"})`});
let depthTouchedMs = -Infinity;
$("c-depth").oninput = () => { depthTouchedMs = performance.now(); $("c-depth-v").textContent = `${Number($("c-depth").value).toFixed(2)} m`; };
$("c-depth").onchange = () => { $("c-depth-soil").checked = false; command("set_depth", {depth_m: Number($("c-depth").value)}); };
$("c-unload").oninput = () => { $("c-unload-v").textContent = `${$("c-unload").value} %`; };
$("c-unload").onchange = () => command("set_unload_speed", {speed_pct: Number($("c-unload").value)});

$("plan").addEventListener("click", ev => {
  if (!S.pick || !views.plan.view) return;
  const r = $("plan").getBoundingClientRect(), [x, y] = views.plan.toSite(ev.clientX - r.left, ev.clientY - r.top);
  const round = v => Math.round(v * 1000) / 1000;
  if (S.pick === "start") {
    const args = {mode: $("c-mode").value, start: {x_m: round(x), y_m: round(y)}, soil: $("c-soil").value,
                  advance: $("c-advance").checked};
    if (!$("c-depth-soil").checked) args.depth_m = Number($("c-depth").value);
    S.startReply = {x, y, ok: true, text: "asking the machine..."};
    command("select_pattern", args, reply => {
      S.startReply = {x, y, ok: reply.ok, text: reply.ok ? `reachable: ${reply.result ? fmt(reply.result.remaining_m3, 2, " m3 to dig") : "selected"}`
                                                         : `${reply.error.code}: ${reply.error.message}`.slice(0, 90),
                      proposed: reply.ok ? null : reply.error.proposed_start || null};  // where the same pass plans, drawn
      scheduleDraw();
    });
  } else {
    const habs = S.terrainAbs ? S.terrainAbs.near(x, y) : NaN, ground = Number.isFinite(habs) ? habs : S.state.machine_pose.h_m;
    command("set_truck", {position: {x_m: round(x), y_m: round(y), h_m: round(ground)}, heading_rad: Number($("c-truck-heading").value) * Math.PI / 180,
                          bed: {length_m: Number($("c-bed-l").value), width_m: Number($("c-bed-w").value), height_m: Number($("c-bed-h").value)}});
  }
  pickMode(null);
  scheduleDraw();
});

// ---- the views -----------------------------------------------------------------------------------

function showView(name) {
  S.view = name;
  for (const v of ["plan", "section", "scene"]) $(v).hidden = v !== name;
  for (const b of document.querySelectorAll("#tabs button")) b.classList.toggle("on", b.dataset.view === name);
  redraw();
}
for (const b of document.querySelectorAll("#tabs button")) b.onclick = () => showView(b.dataset.view);

// Drawing waits for the next animation frame, and no view is drawn more often than every
// DRAW_MIN_MS, nor more than DRAW_SHARE of the main thread's time (a draw that took 60 ms waits
// 240 ms for the next): the page's main thread must stay free to answer the server's pings, and
// on a busy computer, where a draw takes several times longer, the views are drawn less often
// rather than the pings answered late (the console takes a page silent for 0.35 s for a frozen one).
const DRAW_MIN_MS = 100, DRAW_SHARE = 0.2;
let drawQueued = false, lastDrawMs = 0, lastDrawCostMs = 0;
function scheduleDraw() {
  if (drawQueued) return;
  drawQueued = true;
  const wait = Math.max(DRAW_MIN_MS, lastDrawCostMs / DRAW_SHARE);
  setTimeout(() => requestAnimationFrame(() => { drawQueued = false; redraw(); sayReady(); }), Math.max(0, lastDrawMs + wait - performance.now()));
}
function redraw() {
  const v = views[S.view];
  lastDrawMs = performance.now();
  if (v) v.draw();
  lastDrawCostMs = performance.now() - lastDrawMs;
}
window.addEventListener("resize", scheduleDraw);

views.plan = new PlanView($("plan"), S);
views.section = new SectionView($("section"), S);
views.scene = new Scene3D($("scene"), S);
checkLogin();
