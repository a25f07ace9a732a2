"use strict";
function fwdLeft(h) { return [[Math.sin(h), Math.cos(h), 0], [-Math.cos(h), Math.sin(h), 0]]; }
function add3(a, b) { return [a[0] + b[0], a[1] + b[1], a[2] + b[2]]; }
function sc3(a, s) { return [a[0] * s, a[1] * s, a[2] * s]; }
function sub3(a, b) { return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]; }
function cross3(a, b) { return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]; }
function dot3(a, b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
function norm3(a) { const n = Math.hypot(a[0], a[1], a[2]) || 1; return [a[0] / n, a[1] / n, a[2] / n]; }
function apply(F, v) { const R = F[0]; return add3(F[1], add3(add3(sc3(R[0], v[0]), sc3(R[1], v[1])), sc3(R[2], v[2]))); }
const UP = [0, 0, 1];
// frames of the parts: [columns (a, w, b) in display, origin]; as sim.view.pose_frames
function poseFrames(M, j) {
  const o = [0, 0, 0];
  const [fb, lb] = fwdLeft(M.heading_rad), [fu, lu] = fwdLeft(M.heading_rad - j.swing);
  const F = {base: [[fb, lb, UP], o], upper: [[fu, lu, UP], o]};
  const t1 = j.boom, t2 = j.arm, t3 = j.bucket, L1 = M.boom_length_m, L2 = M.arm_length_m;
  const foot = add3(sc3(fu, M.foot_forward_m), sc3(UP, M.foot_height_m));
  const ap = [L1 * Math.cos(t1), L1 * Math.sin(t1)];
  const bp = [ap[0] + L2 * Math.cos(t1 + t2), ap[1] + L2 * Math.sin(t1 + t2)];
  for (const [name, ang, p0] of [["boom", t1, [0, 0]], ["arm", t1 + t2, ap], ["bucket", t1 + t2 + t3, bp]]) {
    const c = Math.cos(ang), s = Math.sin(ang);
    F[name] = [[add3(sc3(fu, c), sc3(UP, s)), lu, add3(sc3(fu, -s), sc3(UP, c))], add3(foot, add3(sc3(fu, p0[0]), sc3(UP, p0[1])))];
  }
  return F;
}
function fourbar(P, th) {  // sim.linkage.FourBarPins.joint, in the arm frame (a, b)
  const dx = P.d[0], dy = P.d[1], ex = P.e * Math.cos(th + P.eo), ey = P.e * Math.sin(th + P.eo);
  const vx = ex - dx, vy = ey - dy, d = Math.hypot(vx, vy), l1 = P.side, l2 = P.link;
  if (!(Math.abs(l1 - l2) < d && d < l1 + l2)) return [P.L2 + dx, dy];
  const a = (l1 * l1 - l2 * l2 + d * d) / (2 * d), h = Math.sqrt(Math.max(l1 * l1 - a * a, 0));
  return [P.L2 + dx + (a * vx - P.branch * h * vy) / d, dy + (a * vy + P.branch * h * vx) / d];
}
const FRAME_NAMES = ["base", "upper", "boom", "arm", "bucket"];
function strutFaces(a, b, lat, r, link, C) {
  const d = sub3(b, a), len = Math.hypot(d[0], d[1], d[2]);
  if (len < 1e-6) return [];
  const u = sc3(d, 1 / len);
  const n1 = norm3(sub3(lat, sc3(u, dot3(lat, u)))), n2 = cross3(u, n1);
  const pieces = link ? [[a, b, r, C.dark]] : [[a, add3(a, sc3(d, 0.58)), r, C.steel], [add3(a, sc3(d, 0.5)), b, 0.5 * r, C.chrome]];
  const out = [];
  for (const [p0, p1, rr, col] of pieces) {
    const cs = [];
    for (let k = 0; k < 4; k++) { const q = k * Math.PI / 2 + Math.PI / 4; cs.push(add3(sc3(n1, rr * Math.cos(q)), sc3(n2, rr * Math.sin(q)))); }
    for (let k = 0; k < 4; k++) { const c0 = cs[k], c1 = cs[(k + 1) % 4]; out.push({v: [add3(p0, c0), add3(p1, c0), add3(p1, c1), add3(p0, c1)], c: col, edge: 1}); }
  }
  return out;
}
function machineFaces(D, j, bucketM3) {  // as sim.view.machine_faces
  const F = poseFrames(D.machine, j), mats = FRAME_NAMES.map(n => F[n]), cols = D.model.colours;
  const C = {}; D.model.names.forEach((n, k) => C[n] = cols[k]);
  const out = [];
  for (const [fr, ci, flag, verts] of D.model.faces) {
    if (flag === 1 && bucketM3 <= 0.02) continue;
    out.push({v: verts.map(p => apply(mats[fr], p)), c: cols[ci], edge: 1});
  }
  const cb = fourbar(D.fourbar, j.bucket), lat = F.upper[0][1];
  const pt = e => e[0] === "fourbar" ? apply(F.arm, [cb[0], e[1], cb[1]]) : apply(F[e[0]], [e[1], e[2], e[3]]);
  for (const s of D.struts) for (const f of strutFaces(pt(s.a), pt(s.b), lat, s.r, !!s.link, C)) out.push(f);
  return out;
}
function shade(v, c, L) {  // as sim.view.shade
  let n = cross3(sub3(v[1], v[0]), sub3(v[2], v[0]));
  if (v.length > 3) n = cross3(sub3(v[2], v[0]), sub3(v[3], v[1]));
  const nn = Math.hypot(n[0], n[1], n[2]);
  const k = 0.45 + 0.55 * (nn > 0 ? Math.abs(dot3(n, L)) / nn : 1);
  return [Math.min(1, c[0] * k), Math.min(1, c[1] * k), Math.min(1, c[2] * k)];
}
function terrainRGB(h, h0, lo, hi) {  // as sim.view.terrain_colours
  const f = Math.max(0, Math.min(1, (h - lo) / (hi - lo + 1e-9)));
  let c = [0.47 + f * 0.33, 0.38 + f * 0.34, 0.25 + f * 0.30];
  const cut = Math.max(0, Math.min(1, (h0 - h) / 0.6)), fill = Math.max(0, Math.min(1, (h - h0) / 0.4));
  if (cut > 0.02) { const s = 0.25 + 0.75 * cut; c = [c[0] + s * (0.45 - c[0]), c[1] + s * (0.22 - c[1]), c[2] + s * (0.62 - c[2])]; }
  if (fill > 0.02) { const s = 0.25 + 0.75 * fill; c = [c[0] + s * (0.35 - c[0]), c[1] + s * (0.55 - c[1]), c[2] + s * (0.22 - c[2])]; }
  return c;
}
function terrainFaces(T, H) {  // H: flat heights (rows north, columns east)
  const nr = T.n.length, nc = T.e.length, out = [];
  let lo = Infinity, hi = -Infinity;
  for (const v of T.h0) { if (v < lo) lo = v; if (v > hi) hi = v; }
  const rgb = new Array(nr * nc);
  for (let k = 0; k < nr * nc; k++) rgb[k] = terrainRGB(H[k], T.h0[k], lo, hi);
  const fp = T.tracks, sh = Math.sin(fp[3]), ch = Math.cos(fp[3]);
  const hidden = (i, j) => {  // the quad's centre under a track (as sim.view._under_tracks)
    const e = (T.e[j] + T.e[j + 1]) / 2, n = (T.n[i] + T.n[i + 1]) / 2, l = Math.abs(-e * ch + n * sh);
    return Math.abs(e * sh + n * ch) < fp[0] && l > fp[1] && l < fp[2];
  };
  for (let i = 0; i < nr - 1; i++) for (let j = 0; j < nc - 1; j++) {
    if (hidden(i, j)) continue;
    const a = i * nc + j, b = (i + 1) * nc + j, c = (i + 1) * nc + j + 1, d = i * nc + j + 1;
    const col = [0, 1, 2].map(q => (rgb[a][q] + rgb[b][q] + rgb[c][q] + rgb[d][q]) / 4);
    out.push({v: [[T.e[j], T.n[i], H[a]], [T.e[j], T.n[i + 1], H[b]], [T.e[j + 1], T.n[i + 1], H[c]], [T.e[j + 1], T.n[i], H[d]]], c: col, edge: 0});
  }
  return out;
}
function loadFaces(TR, heap) {  // as sim.view.load_faces
  const nu = TR.load_shape[0], nv = TR.load_shape[1];
  let top = 0; for (const v of heap) if (v > top) top = v;
  if (top <= 1e-4) return [];
  const [f, l] = fwdLeft(TR.heading_rad), cu = TR.length_m / nu, cv = TR.width_m / nv, out = [];
  const hg = (i, j) => (i < 0 || j < 0 || i >= nu || j >= nv) ? 0 : heap[i * nv + j];
  const corner = (i, j) => (hg(i - 1, j - 1) + hg(i, j - 1) + hg(i - 1, j) + hg(i, j)) / 4;
  const soil = [0.55, 0.40, 0.24];
  for (let i = 0; i < nu; i++) for (let j = 0; j < nv; j++) {
    if (hg(i, j) <= 1e-4) continue;
    const v = [[0, 0], [1, 0], [1, 1], [0, 1]].map(([di, dj]) => {
      const u = -TR.length_m / 2 + (i + di) * cu, w = -TR.width_m / 2 + (j + dj) * cv;
      return [TR.e + u * f[0] + w * l[0], TR.n + u * f[1] + w * l[1], TR.floor + corner(i + di, j + dj)];
    });
    out.push({v: v, c: soil, edge: 0});
  }
  return out;
}
function framesUpTo(frames, t) { let k = -1; while (k + 1 < frames.length && frames[k + 1].t <= t + 1e-9) k++; return k; }
function makeGrid(T) {  // the terrain at time t, kept between calls (frames applied forward)
  const g = {k: -1, H: T.h0.slice()};
  return function (t) {
    const k = framesUpTo(T.frames, t);
    if (k < g.k) { g.k = -1; g.H = T.h0.slice(); }
    for (let q = g.k + 1; q <= k; q++) { const f = T.frames[q]; for (let z = 0; z < f.i.length; z++) g.H[f.i[z]] = f.h[z]; }
    g.k = k;
    return g.H;
  };
}
function heapAt(TR, t, truckM3) {  // as sim.view.Scene.heap_at
  const n = TR.load_shape[0] * TR.load_shape[1];
  if (TR.heaps.length) { const k = framesUpTo(TR.heaps, t); return k >= 0 ? TR.heaps[k].h : new Array(n).fill(0); }
  return new Array(n).fill(truckM3 * TR.swell / (TR.length_m * TR.width_m));
}
function activePass(D, t) { let a = null; for (const p of D.passes || []) { if (p.t <= t + 1e-9) a = p; else break; } return a; }
function jointsAt(D, i) { return {boom: D.joints.boom[i], arm: D.joints.arm[i], bucket: D.joints.bucket[i], swing: D.joints.swing[i]}; }
if (typeof module !== "undefined") module.exports = {poseFrames, fourbar, machineFaces, terrainFaces, loadFaces, shade, makeGrid, heapAt, activePass, jointsAt};
