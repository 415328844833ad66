"""The viewer page's style sheet and script (inline in the page: no server, no network).

The script reads the JSON in ``#btf-meta`` and the base64 slots in ``#btf-data`` (layout and
quantization: :mod:`btfrig.pipeline.viewer`). Its ``weights`` function is a port of
``btfrig.compress.evaluate._Interpolator.weights`` (nearest, nearest4 with inverse chord-angle
weights, barycentric over the embedded Delaunay triangulation with the radial move onto the
hull's inscribed circle); change both together. View and light weights multiply, as in
``BTF.texture``. ``window.btfViewer`` exposes the state and the functions for scripted tests.
"""

PAGE_CSS = """body{font-family:sans-serif;margin:1em;color:#222;background:#fafafa}
h1{font-size:1.3em;margin:.2em 0}.note{color:#555;font-size:.9em}
.warn{color:#8a4b00;background:#fff4e0;padding:.3em .6em;border-left:4px solid #f28e2b;margin:.3em 0}
.row{display:flex;flex-wrap:wrap;gap:18px;align-items:flex-start}
.panel{background:#fff;border:1px solid #ddd;padding:8px;border-radius:4px}
.panel h2{font-size:1em;margin:0 0 4px 0}canvas{display:block}
canvas.pix{image-rendering:pixelated;cursor:crosshair}canvas.hemi{cursor:crosshair;touch-action:none}
table{border-collapse:collapse;font-size:.85em}td,th{padding:1px 6px;text-align:right}
.legend span{display:inline-block;width:10px;height:10px;border-radius:5px;margin:0 3px 0 10px}
label{font-size:.9em;margin-right:10px}#readout{font-size:.85em;font-family:monospace;white-space:pre}"""

PAGE_JS = r"""
(function () {
'use strict';
var M = JSON.parse(document.getElementById('btf-meta').textContent);
var V = M.shape[0], L = M.shape[1], h = M.sub[0], w = M.sub[1], N = h * w * 3;
var raw = atob(document.getElementById('btf-data').textContent.trim());
var Q = new Uint8Array(raw.length);
for (var i = 0; i < raw.length; i++) Q[i] = raw.charCodeAt(i);
raw = null;
if (Q.length !== V * L * N) throw new Error('btf-data holds ' + Q.length + ' bytes, expected ' + V * L * N);
var SQ = new Float64Array(256);
for (var k = 0; k < 256; k++) SQ[k] = Math.fround(Math.pow(Math.fround(k / 255), 2));
var COL = {0: '#b0b0b0', 1: '#f28e2b', 2: '#2ca02c', none: '#1f77b4'};
var NAME = {0: 'missing', 1: 'flagged', 2: 'measured'};
var D2R = Math.PI / 180;

function unit(d) { var n = Math.hypot(d[0], d[1], d[2]); return [d[0] / n, d[1] / n, d[2] / n]; }
function fromAngles(thDeg, phDeg) {
  var t = thDeg * D2R, p = phDeg * D2R;
  return [Math.sin(t) * Math.cos(p), Math.sin(t) * Math.sin(p), Math.cos(t)];
}
function angles(d) {
  var th = Math.acos(Math.max(-1, Math.min(1, d[2]))) / D2R, ph = Math.atan2(d[1], d[0]) / D2R;
  return [th, (ph + 360) % 360];
}

// port of _Interpolator.weights (btfrig/compress/evaluate.py)
function findSimplex(tri, x, y) {
  var T = tri.transform, S = tri.simplices.length / 3, eps = 1e-12;
  for (var s = 0; s < S; s++) {
    var o = 6 * s, dx = x - T[o + 4], dy = y - T[o + 5];
    var b0 = T[o] * dx + T[o + 1] * dy, b1 = T[o + 2] * dx + T[o + 3] * dy;
    if (b0 >= -eps && b1 >= -eps && 1 - b0 - b1 >= -eps) return s;
  }
  return -1;
}
function weights(dirs, tri, qd, method) {
  var q = unit(qd), m = dirs.length, cos = new Float64Array(m), i;
  for (i = 0; i < m; i++) cos[i] = q[0] * dirs[i][0] + q[1] * dirs[i][1] + q[2] * dirs[i][2];
  if (method === 'nearest' || m === 1) {
    var best = 0;
    for (i = 1; i < m; i++) if (cos[i] > cos[best]) best = i;
    return {idx: [best], w: [1]};
  }
  if (method === 'nearest4' || m < 3 || !tri) {
    var order = []; for (i = 0; i < m; i++) order.push(i);
    order.sort(function (a, b) { return cos[b] - cos[a] || a - b; });
    var idx = order.slice(0, Math.min(4, m)), ang = [], ws = [], sum = 0;
    for (i = 0; i < idx.length; i++) {
      var d = dirs[idx[i]];
      var dm = Math.hypot(d[0] - q[0], d[1] - q[1], d[2] - q[2]), dp = Math.hypot(d[0] + q[0], d[1] + q[1], d[2] + q[2]);
      ang.push(2 * Math.atan2(dm, dp));
    }
    if (ang[0] < 1e-7) { ws = idx.map(function (_, j) { return j === 0 ? 1 : 0; }); return {idx: idx, w: ws}; }
    for (i = 0; i < idx.length; i++) { ws.push(1 / Math.max(ang[i], 1e-9)); sum += ws[i]; }
    return {idx: idx, w: ws.map(function (x) { return x / sum; })};
  }
  var x = q[0], y = q[1], r = Math.hypot(x, y), s = findSimplex(tri, x, y);
  if (s < 0) { var f = tri.r_in * 0.999 / Math.max(r, 1e-12); x *= f; y *= f; s = findSimplex(tri, x, y); }
  if (s < 0) s = 0;
  var T = tri.transform, o = 6 * s, dx = x - T[o + 4], dy = y - T[o + 5];
  var b0 = T[o] * dx + T[o + 1] * dy, b1 = T[o + 2] * dx + T[o + 3] * dy;
  var bw = [Math.max(b0, 0), Math.max(b1, 0), Math.max(1 - b0 - b1, 0)], tot = Math.max(bw[0] + bw[1] + bw[2], 1e-12);
  return {idx: [tri.simplices[3 * s], tri.simplices[3 * s + 1], tri.simplices[3 * s + 2]],
          w: bw.map(function (v) { return v / tot; })};
}
function status(v, l) { return M.status ? M.status[v * L + l] : null; }

function texture(vd, ld, method) {
  var a = weights(M.view_dir, M.view_tri, vd, method), b = weights(M.light_dir, M.light_tri, ld, method);
  var out = new Float32Array(N), used = [];
  for (var i = 0; i < a.idx.length; i++) for (var j = 0; j < b.idx.length; j++) {
    var wt = Math.fround(a.w[i] * b.w[j]);
    if (!(wt > 0)) continue;
    var slot = a.idx[i] * L + b.idx[j], sc = M.scale[slot], base = slot * N, f = Math.fround(wt * sc);
    used.push({v: a.idx[i], l: b.idx[j], w: wt});
    if (sc > 0) for (var t = 0; t < N; t++) out[t] += f * SQ[Q[base + t]];
  }
  return {img: out, view: a, light: b, used: used};
}
function texel(v, l, t) {
  var sc = M.scale[v * L + l], base = (v * L + l) * N + 3 * t;
  return [sc * SQ[Q[base]], sc * SQ[Q[base + 1]], sc * SQ[Q[base + 2]]];
}

function el(tag, attrs, parent, text) {
  var e = document.createElement(tag);
  for (var k in attrs) e.setAttribute(k, attrs[k]);
  if (text !== undefined) e.textContent = text;
  if (parent) parent.appendChild(e);
  return e;
}
function srgb(c) { return c <= 0.0031308 ? 12.92 * c : 1.055 * Math.pow(c, 1 / 2.4) - 0.055; }
function tone(x) {
  var v = Math.max(0, x * S.gain);
  if (S.tone === 'reinhard') v = v / (1 + v);
  else if (S.tone === 'filmic') v = (v * (2.51 * v + 0.03)) / (v * (2.43 * v + 0.59) + 0.14);  // ACES fit (Narkowicz)
  return Math.round(255 * srgb(Math.min(1, Math.max(0, v))));
}

var S = {view: [0, 0, 1], light: fromAngles(45, 0), method: 'nearest4', ev: 0, gain: 1, tone: 'linear',
         texel: null, current: null, renders: 0};
var app = document.getElementById('app');
var notes = document.getElementById('notes');
M.notes.forEach(function (n) { el('p', {'class': 'warn'}, notes, n); });
el('p', {'class': M.status ? 'note' : 'warn', id: 'status-note'}, notes, M.status_note);

var top = el('div', {'class': 'row'}, app);
function panel(title, parent) { var p = el('div', {'class': 'panel'}, parent || top); el('h2', {}, p, title); return p; }
var HS = 240, HR = 102;
var pv = panel('View'), pl = panel('Light');
var viewC = el('canvas', {'class': 'hemi', id: 'view-picker', width: HS, height: HS}, pv);
var lightC = el('canvas', {'class': 'hemi', id: 'light-picker', width: HS, height: HS}, pl);
var viewTxt = el('div', {'class': 'note', id: 'view-angles'}, pv), lightTxt = el('div', {'class': 'note', id: 'light-angles'}, pl);
var DISP = 320, pt = panel('Texture'), ptile = panel('Tiled 3 x 3 (seams)');
var texC = el('canvas', {'class': 'pix', id: 'texture', width: DISP, height: Math.round(DISP * h / w)}, pt);
var tileC = el('canvas', {'class': 'pix', id: 'tiled', width: DISP, height: Math.round(DISP * h / w)}, ptile);
var off = el('canvas', {width: w, height: h}), offCtx = off.getContext('2d');

var controls = el('div', {'class': 'panel', id: 'controls'}, app);
controls.style.marginTop = '12px';
var lab = el('label', {}, controls, 'exposure (EV) ');
var evIn = el('input', {type: 'range', id: 'exposure', min: -8, max: 8, step: 0.1, value: 0}, lab);
var evOut = el('span', {id: 'ev-value'}, lab, ' 0.0');
lab = el('label', {}, controls, 'tone mapping ');
var toneSel = el('select', {id: 'tone'}, lab);
[['linear', 'linear (clip)'], ['reinhard', 'Reinhard x/(1+x)'], ['filmic', 'filmic (ACES fit)']].forEach(function (o) {
  el('option', {value: o[0]}, toneSel, o[1]); });
lab = el('label', {}, controls, 'interpolation ');
var interpSel = el('select', {id: 'interp'}, lab);
['nearest4', 'barycentric', 'nearest'].forEach(function (o) { if (o !== 'barycentric' || (M.view_tri && M.light_tri)) el('option', {value: o}, interpSel, o); });
var autoB = el('button', {id: 'auto-exposure'}, controls, 'auto exposure');
var leg = el('div', {'class': 'legend note'}, controls);
(M.status ? [2, 1, 0] : ['none']).forEach(function (s) {
  var sp = el('span', {}, leg); sp.style.background = COL[s];
  leg.appendChild(document.createTextNode(s === 'none' ? 'measured direction (status unknown)' : NAME[s]));
});
leg.appendChild(document.createTextNode('; rings: slots used, size = weight'));

var bottom = el('div', {'class': 'row'}, app);
bottom.style.marginTop = '12px';
var pa = panel('ABRDF of the clicked texel (rows: view slots, columns: light slots)', bottom);
var cell = Math.max(3, Math.min(24, Math.floor(420 / Math.max(V, L))));
var abrdfC = el('canvas', {id: 'abrdf', width: L * cell, height: V * cell}, pa);
var abrdfTxt = el('div', {'class': 'note', id: 'abrdf-note'}, pa, 'click a texel of the texture');
abrdfTxt.style.maxWidth = Math.max(abrdfC.width, 320) + 'px';
var pr = panel('This image', bottom);
var readout = el('div', {id: 'readout'}, pr);

function hemiXY(d) { return [HS / 2 + HR * d[0], HS / 2 - HR * d[1]]; }
function drawHemi(c, dirs, which, q, used) {
  var g = c.getContext('2d'); g.clearRect(0, 0, HS, HS);
  g.fillStyle = '#fff'; g.strokeStyle = '#888'; g.lineWidth = 1;
  g.beginPath(); g.arc(HS / 2, HS / 2, HR, 0, 2 * Math.PI); g.fill(); g.stroke();
  g.setLineDash([3, 3]); g.strokeStyle = '#ccc';
  [30, 60].forEach(function (t) { g.beginPath(); g.arc(HS / 2, HS / 2, HR * Math.sin(t * D2R), 0, 2 * Math.PI); g.stroke(); });
  g.beginPath(); g.moveTo(HS / 2 - HR, HS / 2); g.lineTo(HS / 2 + HR, HS / 2); g.moveTo(HS / 2, HS / 2 - HR); g.lineTo(HS / 2, HS / 2 + HR); g.stroke();
  g.setLineDash([]); g.fillStyle = '#666'; g.font = '10px sans-serif';
  g.fillText('+x', HS / 2 + HR + 2, HS / 2 + 3); g.fillText('+y', HS / 2 - 6, HS / 2 - HR - 3);
  var vbest = S.current ? S.current.view.idx[S.current.view.w.indexOf(Math.max.apply(null, S.current.view.w))] : 0;
  dirs.forEach(function (d, i) {
    var p = hemiXY(d), st = 'none';
    if (M.status) {
      if (which === 'light') st = status(vbest, i);
      else { st = 2; for (var l = 0; l < L; l++) { var s = status(i, l); if (s === 1) st = 1; else if (s === 0 && st === 2) st = 0; } }
    }
    g.fillStyle = COL[st]; g.beginPath(); g.arc(p[0], p[1], 3.2, 0, 2 * Math.PI); g.fill();
  });
  used.idx.forEach(function (i, j) {
    if (!(used.w[j] > 0)) return;
    var p = hemiXY(dirs[i]); g.strokeStyle = '#d62728'; g.lineWidth = 1.5;
    g.beginPath(); g.arc(p[0], p[1], 4 + 10 * used.w[j], 0, 2 * Math.PI); g.stroke();
  });
  var p = hemiXY(q); g.strokeStyle = '#000'; g.lineWidth = 2;
  g.beginPath(); g.moveTo(p[0] - 7, p[1]); g.lineTo(p[0] + 7, p[1]); g.moveTo(p[0], p[1] - 7); g.lineTo(p[0], p[1] + 7); g.stroke();
}
function fmtDir(d) { var a = angles(d); return 'theta ' + a[0].toFixed(1) + ' deg, phi ' + a[1].toFixed(1) + ' deg'; }

function render() {
  var R = texture(S.view, S.light, S.method); S.current = R; S.renders++;
  var im = offCtx.createImageData(w, h), px = im.data;
  for (var t = 0, n = w * h; t < n; t++) {
    px[4 * t] = tone(R.img[3 * t]); px[4 * t + 1] = tone(R.img[3 * t + 1]); px[4 * t + 2] = tone(R.img[3 * t + 2]); px[4 * t + 3] = 255;
  }
  offCtx.putImageData(im, 0, 0);
  var g = texC.getContext('2d'); g.imageSmoothingEnabled = false;
  g.drawImage(off, 0, 0, texC.width, texC.height);
  if (S.texel) {
    var sx = texC.width / w, sy = texC.height / h;
    g.strokeStyle = '#ff00ff'; g.lineWidth = 2; g.strokeRect(S.texel.col * sx - 2, S.texel.row * sy - 2, sx + 4, sy + 4);
  }
  var gt = tileC.getContext('2d'); gt.imageSmoothingEnabled = false;
  var tw = tileC.width / 3, th = tileC.height / 3;
  for (var a = 0; a < 3; a++) for (var b = 0; b < 3; b++) gt.drawImage(off, a * tw, b * th, tw, th);
  drawHemi(viewC, M.view_dir, 'view', S.view, R.view);
  drawHemi(lightC, M.light_dir, 'light', S.light, R.light);
  viewTxt.textContent = fmtDir(S.view); lightTxt.textContent = fmtDir(S.light);
  var lines = ['interpolation ' + S.method + ', exposure ' + S.ev.toFixed(1) + ' EV, ' + S.tone,
               'slots used (view, light: weight):'];
  var bad = [];
  R.used.forEach(function (u) {
    var s = status(u.v, u.l);
    lines.push('  v' + u.v + ' l' + u.l + ': ' + u.w.toFixed(3) + (s === null ? '' : '  ' + NAME[s]));
    if (s !== null && s !== 2) bad.push('(v' + u.v + ', l' + u.l + ') ' + NAME[s]);
  });
  var mx = 0, mean = 0;
  for (var t2 = 0; t2 < N; t2++) { mx = Math.max(mx, R.img[t2]); mean += R.img[t2]; }
  lines.push('image: ' + w + 'x' + h + ' texels, mean ' + (mean / N).toPrecision(4) + ', max ' + mx.toPrecision(4) +
             ' (' + (M.meta.units || 'linear') + ', ' + (M.meta.colour_space || '') + ')');
  if (bad.length) lines.push('uses shots not measured: ' + bad.join(', ') + '\n  (the codec filled them from the nearest usable light)');
  if (S.texel) { var vv = R.img.subarray(3 * S.texel.t, 3 * S.texel.t + 3);
    lines.push('texel row ' + S.texel.row + ' col ' + S.texel.col + ': RGB ' + Array.from(vv).map(function (x) { return x.toPrecision(4); }).join(' ')); }
  readout.textContent = lines.join('\n');
  drawAbrdf();
  document.body.setAttribute('data-renders', String(S.renders));
}

function drawAbrdf() {
  var g = abrdfC.getContext('2d');
  if (!S.texel) { g.fillStyle = '#eee'; g.fillRect(0, 0, abrdfC.width, abrdfC.height); return; }
  var t = S.texel.t, vals = new Float32Array(V * L * 3);
  for (var v = 0; v < V; v++) for (var l = 0; l < L; l++) {
    var x = texel(v, l, t); vals.set(x, 3 * (v * L + l));
    g.fillStyle = 'rgb(' + tone(x[0]) + ',' + tone(x[1]) + ',' + tone(x[2]) + ')';
    g.fillRect(l * cell, v * cell, cell, cell);
    var s = status(v, l);
    if (s === 1 || s === 0) {
      g.strokeStyle = COL[s]; g.lineWidth = Math.max(1, cell / 6);
      g.beginPath(); g.moveTo(l * cell + 1, v * cell + 1); g.lineTo((l + 1) * cell - 1, (v + 1) * cell - 1);
      g.moveTo((l + 1) * cell - 1, v * cell + 1); g.lineTo(l * cell + 1, (v + 1) * cell - 1); g.stroke();
    }
  }
  g.strokeStyle = '#d62728'; g.lineWidth = 1;
  S.current.used.forEach(function (u) { g.strokeRect(u.l * cell + 0.5, u.v * cell + 0.5, cell - 1, cell - 1); });
  S.abrdf = {texel: S.texel, values: vals};
  abrdfTxt.textContent = 'texel row ' + S.texel.row + ', col ' + S.texel.col + ' (of ' + h + 'x' + w +
    '); red frames: the slots in the current image' + (M.status ? '; crosses: flagged (orange) / missing (grey)' : '') +
    '; click a cell to jump to that slot';
  abrdfC.setAttribute('data-texel', S.texel.row + ',' + S.texel.col);
}

function dirFromEvent(c, ev) {
  var r = c.getBoundingClientRect();
  var x = ((ev.clientX - r.left) * HS / r.width - HS / 2) / HR, y = (HS / 2 - (ev.clientY - r.top) * HS / r.height) / HR;
  var rr = Math.hypot(x, y), rmax = Math.sin(89 * D2R);
  if (rr > rmax) { x *= rmax / rr; y *= rmax / rr; rr = rmax; }
  return [x, y, Math.sqrt(Math.max(0, 1 - rr * rr))];
}
function hemiInput(c, key) {
  var down = false;
  c.addEventListener('pointerdown', function (ev) { down = true; if (c.setPointerCapture) c.setPointerCapture(ev.pointerId); S[key] = dirFromEvent(c, ev); render(); });
  c.addEventListener('pointermove', function (ev) { if (down) { S[key] = dirFromEvent(c, ev); render(); } });
  c.addEventListener('pointerup', function () { down = false; });
  c.addEventListener('pointercancel', function () { down = false; });
}
hemiInput(viewC, 'view'); hemiInput(lightC, 'light');
function pickTexel(c, ev, tiles) {
  var r = c.getBoundingClientRect();
  var fx = (ev.clientX - r.left) / r.width * tiles, fy = (ev.clientY - r.top) / r.height * tiles;
  var col = Math.min(w - 1, Math.floor((fx % 1) * w)), row = Math.min(h - 1, Math.floor((fy % 1) * h));
  S.texel = {row: row, col: col, t: row * w + col}; render();
}
texC.addEventListener('click', function (ev) { pickTexel(texC, ev, 1); });
tileC.addEventListener('click', function (ev) { pickTexel(tileC, ev, 3); });
abrdfC.addEventListener('click', function (ev) {
  var r = abrdfC.getBoundingClientRect();
  var l = Math.floor((ev.clientX - r.left) / r.width * L), v = Math.floor((ev.clientY - r.top) / r.height * V);
  if (v >= 0 && v < V && l >= 0 && l < L) { S.view = M.view_dir[v].slice(); S.light = M.light_dir[l].slice(); render(); }
});
evIn.addEventListener('input', function () { S.ev = parseFloat(evIn.value); S.gain = Math.pow(2, S.ev); evOut.textContent = ' ' + S.ev.toFixed(1); render(); });
toneSel.addEventListener('change', function () { S.tone = toneSel.value; render(); });
interpSel.addEventListener('change', function () { S.method = interpSel.value; render(); });
autoB.addEventListener('click', function () {
  var img = S.current.img, lum = [];
  for (var t = 0; t < img.length; t += 3) lum.push((img[t] + img[t + 1] + img[t + 2]) / 3);
  lum.sort(function (a, b) { return a - b; });
  var p = lum[Math.floor(0.99 * (lum.length - 1))];
  S.ev = p > 0 ? Math.max(-8, Math.min(8, Math.round(10 * Math.log2(0.9 / p)) / 10)) : 0;
  S.gain = Math.pow(2, S.ev); evIn.value = S.ev; evOut.textContent = ' ' + S.ev.toFixed(1); render();
});

render();
window.btfViewer = {
  meta: M, state: S, weights: weights, texture: texture, texel: texel, render: render,
  image: function () { return Array.from(S.current.img); },
  // client coordinates of a direction on a picker, for scripted clicks
  pickerPoint: function (which, d) {
    var c = which === 'view' ? viewC : lightC, r = c.getBoundingClientRect(), p = hemiXY(unit(d));
    return [r.left + p[0] * r.width / HS, r.top + p[1] * r.height / HS];
  },
  texelPoint: function (row, col) {
    var r = texC.getBoundingClientRect();
    return [r.left + (col + 0.5) * r.width / w, r.top + (row + 0.5) * r.height / h];
  }
};
document.body.setAttribute('data-ready', '1');
})();
"""
