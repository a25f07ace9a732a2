"use strict";
const D = JSON.parse(document.getElementById("data").textContent);
const cv = document.getElementById("view"), ctx = cv.getContext("2d");
const slider = document.getElementById("t"), clock = document.getElementById("clock"), info = document.getElementById("info");
const N = D.t.length;
slider.max = N - 1;
const trailSel = document.getElementById("trail"), speedSel = document.getElementById("speed");
let az = D.machine.heading_rad + Math.PI - 0.65, el = 0.52, zoom = 34, pan = [0, 0], playing = false;
const grid = D.terrain ? makeGrid(D.terrain) : null;
const truckFaces = D.truck ? D.truck.faces.map(([ci, flat]) => { const v = []; for (let k = 0; k < flat.length; k += 3) v.push([flat[k], flat[k + 1], flat[k + 2]]); return {v: v, c: D.model.colours[ci], edge: 1}; }) : [];
const designFaces = [];
if (D.design) { const f = D.design.tris; for (let k = 0; k < f.length; k += 9) designFaces.push({v: [[f[k], f[k+1], f[k+2]], [f[k+3], f[k+4], f[k+5]], [f[k+6], f[k+7], f[k+8]]], c: D.design.rgba, alpha: D.design.rgba[3], edge: 2}); }  // (drawn over the ground: no lift needed)
const cx = (D.focus[0] + D.focus[1]) / 2, cy = (D.focus[2] + D.focus[3]) / 2;  // the view turns about the focus' centre
zoom = 0.62 * Math.min(cv.width, cv.height) / Math.max(D.focus[1] - D.focus[0], D.focus[3] - D.focus[2]) * 1.6;
function proj(p) {  // orthographic: the viewer on the horizontal bearing (sin az, cos az), raised by el
  const e = p[0] - cx, n = p[1] - cy, u = p[2];
  const x1 = n * Math.sin(az) - e * Math.cos(az), y1 = e * Math.sin(az) + n * Math.cos(az);  // viewer toward +y1, east to the right
  return [cv.width / 2 + pan[0] + zoom * x1, cv.height * 0.58 + pan[1] + zoom * (y1 * Math.sin(el) - u * Math.cos(el)), -y1 * Math.cos(el) - u * Math.sin(el)];
}
function rgb(c, a) { return `rgba(${Math.round(255 * c[0])},${Math.round(255 * c[1])},${Math.round(255 * c[2])},${a === undefined ? 1 : a})`; }
function polyline(pts, colour, width, dash) {
  if (pts.length < 2) return;
  ctx.strokeStyle = colour; ctx.lineWidth = width; ctx.setLineDash(dash || []); ctx.beginPath();
  pts.forEach((p, k) => { const q = proj(p); if (k) ctx.lineTo(q[0], q[1]); else ctx.moveTo(q[0], q[1]); });
  ctx.stroke(); ctx.setLineDash([]);
}
function flatPts(a, k0, k1) { const out = []; for (let k = k0; k < k1; k++) out.push([a[3 * k], a[3 * k + 1], a[3 * k + 2]]); return out; }
function lower(t) { let lo = 0, hi = N - 1; while (lo < hi) { const m = (lo + hi) >> 1; if (D.t[m] < t) lo = m + 1; else hi = m; } return lo; }
function legend() {
  const items = [["machine", rgb(D.model.colours[D.model.names.indexOf("yellow")]), 0]];
  if (D.terrain) items.push(["present terrain", "rgb(179,158,117)", 0], ["cut below the start", "rgb(115,56,158)", 0]);
  if (D.design) items.push(["design surface", rgb(D.design.rgba, 0.55), 0]);
  if (D.truck) items.push(["truck and its load", rgb(D.model.colours[D.model.names.indexOf("truck_body")]), 0]);
  if (D.passes || D.planned) items.push(["planned tip trajectory", "#1f4fd8", 2]);
  const tv = +trailSel.value, trail = tv >= 1e8 ? "all" : tv >= 120 ? `last ${tv / 60} min` : `last ${tv} s`;
  items.push([`executed tip trajectory (${trail})`, "#e3121b", 1]);
  ctx.font = "13px sans-serif"; ctx.fillStyle = "rgba(255,255,255,0.85)"; ctx.fillRect(10, 10, 265, 10 + 20 * items.length);
  items.forEach(([label, col, kind], k) => {
    const y = 26 + 20 * k;
    if (kind) { ctx.strokeStyle = col; ctx.lineWidth = 2.5; ctx.setLineDash(kind === 2 ? [6, 4] : []); ctx.beginPath(); ctx.moveTo(18, y - 4); ctx.lineTo(46, y - 4); ctx.stroke(); ctx.setLineDash([]); }
    else { ctx.fillStyle = col; ctx.fillRect(18, y - 11, 28, 13); }
    ctx.fillStyle = "#222"; ctx.fillText(label, 54, y);
  });
}
function paint(faces, L) {
  const items = faces.map(f => { const q = f.v.map(proj); let z = 0; for (const p of q) z += p[2]; return [z / q.length, q, f]; });
  items.sort((a, b) => b[0] - a[0]);  // far to near
  ctx.lineJoin = "round";
  for (const [, q, f] of items) {
    ctx.beginPath(); ctx.moveTo(q[0][0], q[0][1]); for (let k = 1; k < q.length; k++) ctx.lineTo(q[k][0], q[k][1]); ctx.closePath();
    const col = f.edge === 2 ? f.c : shade(f.v, f.c, L);
    ctx.fillStyle = rgb(col, f.alpha); ctx.fill();
    if (f.edge === 1) { ctx.strokeStyle = rgb(col.map(c => 0.7 * c)); ctx.lineWidth = 0.6; ctx.stroke(); }
    else if (f.edge === 2) { ctx.strokeStyle = "rgba(10,110,160,0.6)"; ctx.lineWidth = 0.6; ctx.stroke(); }
    else { ctx.strokeStyle = ctx.fillStyle; ctx.lineWidth = 0.7; ctx.stroke(); }
  }
}
function draw(i) {
  ctx.clearRect(0, 0, cv.width, cv.height);
  const t = D.t[i], j = jointsAt(D, i), L = D.light;
  let solids = truckFaces.concat(machineFaces(D, j, D.vol.bucket[i]));
  if (D.truck) solids = solids.concat(loadFaces(D.truck, heapAt(D.truck, t, D.vol.truck[i])));
  // layers in order, each sorted far to near (as the PNG): the ground, the design over it, the solids on it
  for (const layer of [grid ? terrainFaces(D.terrain, grid(t)) : [], designFaces, solids]) paint(layer, L);
  const k0 = lower(t - +trailSel.value);
  let kind = "";
  polyline(flatPts(D.tip, k0, i + 1), "#e3121b", 3);
  if (D.passes) { const p = activePass(D, t); if (p) { polyline(flatPts(p.p, 0, p.p.length / 3), "#1f4fd8", 2, [7, 5]); kind = p.kind; } }
  else if (D.planned) polyline(flatPts(D.planned, k0, i + 1), "#1f4fd8", 2, [7, 5]);
  const tp = proj([D.tip[3 * i], D.tip[3 * i + 1], D.tip[3 * i + 2]]);
  ctx.fillStyle = "#e3121b"; ctx.beginPath(); ctx.arc(tp[0], tp[1], 3.5, 0, 2 * Math.PI); ctx.fill();
  legend();
  slider.value = i;
  const phase = D.phase && D.phase[i] >= 0 ? D.phases[D.phase[i]] : kind;
  clock.textContent = `t = ${t.toFixed(1)} s` + (phase ? `  ${phase}` : "");
  const v = D.vol;
  info.textContent = `bucket ${v.bucket[i].toFixed(3)}  truck ${v.truck[i].toFixed(3)}  spilled ${v.spilled[i].toFixed(3)}  removed ${v.removed[i].toFixed(3)} m3 (bank)` +
    `   joints boom ${j.boom.toFixed(3)} arm ${j.arm.toFixed(3)} bucket ${j.bucket.toFixed(3)} swing ${j.swing.toFixed(3)} rad` +
    `\norigin X ${D.origin[0].toFixed(2)} Y ${D.origin[1].toFixed(2)} H ${D.origin[2].toFixed(2)} m (site frame)` + (D.title ? `   ${D.title}` : "") +
    (D.decimated > 1 ? `   (every ${D.decimated}th sample)` : "");
}
slider.addEventListener("input", () => draw(+slider.value));
trailSel.addEventListener("change", () => draw(+slider.value));
const playBtn = document.getElementById("play");
let wall0 = 0, sim0 = 0;
playBtn.addEventListener("click", () => {
  playing = !playing; playBtn.textContent = playing ? "pause" : "play";
  if (playing) { if (+slider.value >= N - 1) slider.value = 0; wall0 = performance.now(); sim0 = D.t[+slider.value]; requestAnimationFrame(tick); }
});
speedSel.addEventListener("change", () => { wall0 = performance.now(); sim0 = D.t[+slider.value]; });
function tick(now) {
  if (!playing) return;
  const t = sim0 + (now - wall0) / 1000 * +speedSel.value;
  let i = lower(t);
  if (i >= N - 1) { i = N - 1; playing = false; playBtn.textContent = "play"; }
  draw(i);
  if (playing) requestAnimationFrame(tick);
}
let drag = null;
cv.addEventListener("mousedown", e => { drag = [e.clientX, e.clientY, az, el, pan[0], pan[1], e.shiftKey]; cv.style.cursor = "grabbing"; });
window.addEventListener("mouseup", () => { drag = null; cv.style.cursor = "grab"; });
window.addEventListener("mousemove", e => {
  if (!drag) return;
  const dx = e.clientX - drag[0], dy = e.clientY - drag[1];
  if (drag[6]) pan = [drag[4] + dx, drag[5] + dy];
  else { az = drag[2] + dx * 0.01; el = Math.max(0.05, Math.min(1.55, drag[3] + dy * 0.01)); }
  if (!playing) draw(+slider.value);
});
cv.addEventListener("wheel", e => { e.preventDefault(); zoom *= e.deltaY < 0 ? 1.1 : 1 / 1.1; if (!playing) draw(+slider.value); }, {passive: false});
draw(lower(__START_T__));
