// The visor browser demo: the wasm build of visor-core drives everything; this file draws.
import init, { Demo, BrowserTrainer } from './pkg/visor_wasm.js';

const COLORS = { mnmd3bc: '#d62728', td3bc: '#1f77b4', mfac: '#2ca02c', ibvs: '#ff7f0e' };
const $ = (id) => document.getElementById(id);
const state = { demo: null, playing: true, speed: 1, yaw: -0.9, pitch: 0.45, drawing: null, stepMicros: NaN, policies: {}, timeMs: 0, timedSteps: 0, trainer: null };

function showError(msg) {
  const e = $('error');
  e.textContent = msg;
  e.hidden = !msg;
}

function selectedControllers() {
  return [...document.querySelectorAll('#ctrls input:checked')].map((i) => i.value)
    .filter((k) => (k !== 'mnmd3bc' && k !== 'td3bc') || state.policies[k]);
}

async function loadDefaultPolicies(arm) {
  state.policies = {};
  const names = [];
  for (const algo of ['mnmd3bc', 'td3bc']) {
    const file = `policies/${arm}_${algo}.safetensors`;
    const resp = await fetch(file);
    if (!resp.ok) { names.push(`${algo}: none bundled`); continue; }
    const bytes = new Uint8Array(await resp.arrayBuffer());
    state.demo.load_policy(bytes, file);
    state.policies[algo] = file;
    names.push(file);
  }
  $('policyinfo').textContent = names.join(', ');
}

async function setArm(arm) {
  if (state.demo) state.demo.free();
  state.timeMs = 0; state.timedSteps = 0;
  state.demo = new Demo(arm);
  await loadDefaultPolicies(arm);
  applyExperiment();
  state.demo.set_controllers(selectedControllers().join(','));
  state.demo.set_noise($('noise').checked);
}

function applyExperiment() {
  const exp = $('experiment').value;
  if (exp !== 'draw') state.demo.set_experiment(exp);
}

function reset() {
  state.demo.set_controllers(selectedControllers().join(','));
  state.demo.reset();
}

// ---- 3-D view: a small perspective projection, z up.
function project3(p, w, h, centre, scale) {
  const [x, y, z] = [p[0] - centre[0], p[1] - centre[1], p[2] - centre[2]];
  const cy = Math.cos(state.yaw), sy = Math.sin(state.yaw), cp = Math.cos(state.pitch), sp = Math.sin(state.pitch);
  const xr = cy * x - sy * y, yr = sy * x + cy * y;
  const depth = cp * yr + sp * z, up = -sp * yr + cp * z;
  const f = 3.0 / (3.0 + depth);
  return [w / 2 + scale * xr * f, h / 2 - scale * up * f];
}

function polyline(ctx, pts, toScreen) {
  ctx.beginPath();
  for (let i = 0; i < pts.length; i += 3) {
    const [x, y] = toScreen([pts[i], pts[i + 1], pts[i + 2]]);
    if (i === 0) ctx.moveTo(x, y); else ctx.lineTo(x, y);
  }
  ctx.stroke();
}

function drawWorld(keys) {
  const c = $('world'), ctx = c.getContext('2d'), d = state.demo;
  ctx.clearRect(0, 0, c.width, c.height);
  const cam = d.camera();
  // Centre the view between the camera and the target path.
  const tp0 = d.target_path();
  let m = [0, 0, 0];
  for (let i = 0; i < tp0.length; i += 3) { m[0] += tp0[i]; m[1] += tp0[i + 1]; m[2] += tp0[i + 2]; }
  m = m.map((v) => v / Math.max(1, tp0.length / 3));
  const centre = [(m[0] + cam[3]) / 2, (m[1] + cam[7]) / 2, (m[2] + cam[11]) / 2 - 0.1], scale = 620;
  const S = (p) => project3(p, c.width, c.height, centre, scale);
  // Ground grid.
  ctx.strokeStyle = '#e3e6ec'; ctx.lineWidth = 1;
  for (let i = -5; i <= 5; i++) {
    polyline(ctx, [i * 0.2, -1, 0, i * 0.2, 1, 0], S);
    polyline(ctx, [-1, i * 0.2, 0, 1, i * 0.2, 0], S);
  }
  // Camera: position and a small frustum along its +z.
  const t = [cam[3], cam[7], cam[11]];
  const R = (c0) => [cam[c0], cam[4 + c0], cam[8 + c0]];
  const [X, Y, Z] = [R(0), R(1), R(2)];
  ctx.strokeStyle = '#6b7280'; ctx.lineWidth = 1.5;
  for (const [a, b] of [[-1, -1], [1, -1], [1, 1], [-1, 1]]) {
    const q = [0, 1, 2].map((k) => t[k] + 0.12 * Z[k] + 0.06 * a * X[k] + 0.04 * b * Y[k]);
    polyline(ctx, [...t, ...q], S);
  }
  ctx.fillStyle = '#374151';
  const [cx, cy] = S(t); ctx.fillRect(cx - 5, cy - 5, 10, 10);
  ctx.fillText('camera', cx + 8, cy - 6);
  // Target path and target.
  ctx.strokeStyle = '#111827'; ctx.setLineDash([4, 4]); ctx.lineWidth = 1.2;
  polyline(ctx, d.target_path(), S); ctx.setLineDash([]);
  const tp = S(d.target_point());
  ctx.fillStyle = '#111827'; ctx.beginPath(); ctx.arc(tp[0], tp[1], 5, 0, 7); ctx.fill();
  // Each controller's arm and trail.
  keys.forEach((k, i) => {
    ctx.strokeStyle = COLORS[k]; ctx.globalAlpha = 0.55; ctx.lineWidth = 1.5;
    polyline(ctx, d.trail(i), S);
    ctx.globalAlpha = 1; ctx.lineWidth = 4; ctx.lineCap = 'round';
    const j = d.joint_points(i);
    polyline(ctx, j, S);
    ctx.fillStyle = COLORS[k];
    for (let m = 0; m < j.length; m += 3) { const [x, y] = S([j[m], j[m + 1], j[m + 2]]); ctx.beginPath(); ctx.arc(x, y, 3, 0, 7); ctx.fill(); }
  });
}

// ---- Camera image view.
function imageScale() {
  const cam = state.demo.camera(), c = $('image');
  const w = cam[20], h = cam[21];
  const s = Math.min(c.width / w, c.height / h);
  return { s, ox: (c.width - w * s) / 2, oy: (c.height - h * s) / 2, w, h };
}

function worldToImage(p, cam) {
  const d = [p[0] - cam[3], p[1] - cam[7], p[2] - cam[11]];
  const x = cam[0] * d[0] + cam[4] * d[1] + cam[8] * d[2];
  const y = cam[1] * d[0] + cam[5] * d[1] + cam[9] * d[2];
  const z = cam[2] * d[0] + cam[6] * d[1] + cam[10] * d[2];
  return [cam[16] * x / z + cam[18], cam[17] * y / z + cam[19]];
}

function drawImage(keys) {
  const c = $('image'), ctx = c.getContext('2d'), d = state.demo, cam = d.camera();
  const { s, ox, oy, w, h } = imageScale();
  ctx.clearRect(0, 0, c.width, c.height);
  ctx.fillStyle = '#20242c'; ctx.fillRect(ox, oy, w * s, h * s);
  const P = (u, v) => [ox + u * s, oy + v * s];
  const path = d.target_path();
  ctx.strokeStyle = '#9ca3af'; ctx.setLineDash([3, 3]); ctx.beginPath();
  for (let i = 0; i < path.length; i += 3) {
    const [u, v] = worldToImage([path[i], path[i + 1], path[i + 2]], cam);
    const [x, y] = P(u, v);
    if (i === 0) ctx.moveTo(x, y); else ctx.lineTo(x, y);
  }
  ctx.stroke(); ctx.setLineDash([]);
  if (state.drawing && state.drawing.length > 2) {
    ctx.strokeStyle = '#fde68a'; ctx.beginPath();
    for (let i = 0; i < state.drawing.length; i += 2) { const [x, y] = P(state.drawing[i], state.drawing[i + 1]); if (i === 0) ctx.moveTo(x, y); else ctx.lineTo(x, y); }
    ctx.stroke();
  }
  const t = d.target_features(); const [tx, ty] = P(t[0], t[1]);
  ctx.strokeStyle = '#fff'; ctx.lineWidth = 2; ctx.beginPath();
  ctx.moveTo(tx - 8, ty); ctx.lineTo(tx + 8, ty); ctx.moveTo(tx, ty - 8); ctx.lineTo(tx, ty + 8); ctx.stroke();
  keys.forEach((k, i) => {
    const f = d.features(i); const [x, y] = P(f[0], f[1]);
    ctx.fillStyle = COLORS[k]; ctx.beginPath(); ctx.arc(x, y, 5, 0, 7); ctx.fill();
  });
  ctx.fillStyle = '#cbd5e1'; ctx.font = '11px sans-serif';
  ctx.fillText(`${w} × ${h} px`, ox + 6, oy + 14);
}

// ---- Error plot.
function drawPlot(keys) {
  const c = $('plot'), ctx = c.getContext('2d'), d = state.demo;
  ctx.clearRect(0, 0, c.width, c.height);
  const series = keys.map((k, i) => d.errors(i));
  let ymax = 10;
  for (const s of series) for (const v of s) ymax = Math.max(ymax, Math.min(v, 400));
  const L = 40, B = 20, W = c.width - L - 8, H = c.height - B - 8;
  ctx.strokeStyle = '#d1d5db'; ctx.fillStyle = '#6b7280'; ctx.font = '11px sans-serif'; ctx.lineWidth = 1;
  for (let g = 0; g <= 4; g++) {
    const y = 8 + H - (g / 4) * H;
    ctx.beginPath(); ctx.moveTo(L, y); ctx.lineTo(L + W, y); ctx.stroke();
    ctx.fillText((ymax * g / 4).toFixed(0), 4, y + 4);
  }
  ctx.fillText('last 400 steps', L + W - 80, c.height - 4);
  keys.forEach((k, i) => {
    const s = series[i]; if (!s.length) return;
    ctx.strokeStyle = COLORS[k]; ctx.lineWidth = 1.6; ctx.beginPath();
    s.forEach((v, j) => { const x = L + (j / 399) * W, y = 8 + H - (Math.min(v, ymax) / ymax) * H; if (j === 0) ctx.moveTo(x, y); else ctx.lineTo(x, y); });
    ctx.stroke();
  });
}

function drawStats(keys) {
  const d = state.demo, names = d.controller_names();
  const rows = keys.map((k, i) => {
    const f = d.features(i);
    return `<tr data-key="${k}"><td><span class="swatch" style="background:${COLORS[k]}"></span>${names[i]}</td>` +
      `<td class="mean">${d.mean_error(i).toFixed(2)}</td><td class="recent">${d.recent_error(i, 50).toFixed(2)}</td>` +
      `<td>${f.map((v) => v.toFixed(0)).join(', ')}</td></tr>`;
  });
  document.querySelector('#stats tbody').innerHTML = rows.join('');
  const us = state.stepMicros;
  $('timing').textContent = isFinite(us)
    ? `one control step (controller + simulation): ${us.toFixed(1)} µs per controller, ${(us * keys.length).toFixed(1)} µs for all ${keys.length}`
    : 'one control step: –';
  $('stepcount').textContent = `steps: ${d.steps()}`;
}

function draw() {
  const keys = state.demo.controller_keys();
  drawWorld(keys); drawImage(keys); drawPlot(keys); drawStats(keys);
}

// Step time: total time over total controller-steps since the arm was loaded. A single frame's
// steps take less than the browser's timer resolution (often 100 µs), so only sums are honest.
function stepN(n) {
  const k = Math.max(1, state.demo.controller_keys().length);
  const t0 = performance.now();
  state.demo.step(n);
  state.timeMs += performance.now() - t0;
  state.timedSteps += n * k;
  state.stepMicros = state.timedSteps ? (state.timeMs * 1000) / state.timedSteps : NaN;
}

// Training in the page: a few gradient steps per frame, then the policy replaces MN-MD3+BC's.
function trainTick() {
  const t = state.trainer;
  if (!t) return;
  // About 12 ms of training per frame keeps the page responsive while it learns.
  const t0 = performance.now();
  let done = t.train(5);
  while (!t.done() && performance.now() - t0 < 12) done = t.train(5);
  $('trainstatus').textContent = `training here: ${done} / ${t.total_steps()} steps on ${t.transitions()} transitions, critic loss ${t.critic_loss().toFixed(4)}`;
  if (t.done()) {
    const name = 'trained-in-this-page.safetensors';
    state.demo.load_policy(t.policy_bytes(), name);
    state.policies.mnmd3bc = name;
    $('policyinfo').textContent = Object.values(state.policies).join(', ');
    state.demo.set_controllers(selectedControllers().join(','));
    $('trainstatus').textContent += ' — done: MN-MD3+BC now runs the policy trained here';
    t.free();
    state.trainer = null;
    state.trainedHere = true;
  }
}

function frame() {
  try {
    trainTick();
    if (state.playing) stepN(state.speed);
    draw();
  } catch (e) {
    showError(String(e.message || e));
    state.playing = false; $('play').textContent = 'Play';
  }
  requestAnimationFrame(frame);
}

function imageUV(ev) {
  const r = $('image').getBoundingClientRect();
  const { s, ox, oy } = imageScale();
  return [(ev.clientX - r.left - ox) / s, (ev.clientY - r.top - oy) / s];
}

function wire() {
  $('arm').onchange = async () => { showError(''); await setArm($('arm').value); };
  $('experiment').onchange = () => { showError(''); try { applyExperiment(); } catch (e) { showError(String(e.message || e)); } };
  document.querySelectorAll('#ctrls input').forEach((i) => { i.onchange = () => { state.demo.set_controllers(selectedControllers().join(',')); }; });
  $('speed').oninput = () => { state.speed = +$('speed').value; $('speedv').textContent = state.speed; };
  $('noise').onchange = () => state.demo.set_noise($('noise').checked);
  $('play').onclick = () => { state.playing = !state.playing; $('play').textContent = state.playing ? 'Pause' : 'Play'; };
  $('reset').onclick = () => reset();
  $('trainhere').onclick = () => {
    if (state.trainer) return;
    try {
      state.trainedHere = false;
      // 100 episodes of 128 steps (many short walks cover more of the joint space than a few
      // long ones: README's collection study) and 20,000 gradient steps: about 15 s in the page.
      state.trainer = new BrowserTrainer(state.demo.arm(), 100, 128, 20000, 7);
    } catch (e) { showError(String(e.message || e)); }
  };
  $('policyfile').onchange = async () => {
    const file = $('policyfile').files[0]; if (!file) return;
    try {
      const key = state.demo.load_policy(new Uint8Array(await file.arrayBuffer()), file.name);
      state.policies[key] = file.name;
      $('policyinfo').textContent = Object.values(state.policies).join(', ');
      state.demo.set_controllers(selectedControllers().join(','));
      showError('');
    } catch (e) {
      showError(`Could not load ${file.name}: ${e.message || e}. The demo keeps the previous policy.`);
    }
  };
  const img = $('image');
  img.onmousedown = (ev) => {
    const [u, v] = imageUV(ev);
    if ($('experiment').value === 'draw') { state.drawing = [u, v]; return; }
    try { $('experiment').value = 'static'; state.demo.set_static_target(u, v); showError(''); } catch (e) { showError(String(e.message || e)); }
  };
  img.onmousemove = (ev) => { if (state.drawing) state.drawing.push(...imageUV(ev)); };
  img.onmouseup = () => {
    if (!state.drawing) return;
    try { state.demo.set_drawn_path(new Float64Array(state.drawing)); showError(''); } catch (e) { showError(String(e.message || e)); }
    state.drawing = null;
  };
  const w = $('world'); let drag = null;
  w.onmousedown = (ev) => { drag = [ev.clientX, ev.clientY]; };
  window.addEventListener('mouseup', () => { drag = null; });
  w.onmousemove = (ev) => {
    if (!drag) return;
    state.yaw += (ev.clientX - drag[0]) * 0.01; state.pitch = Math.max(-1.4, Math.min(1.4, state.pitch + (ev.clientY - drag[1]) * 0.01));
    drag = [ev.clientX, ev.clientY];
  };
}

async function main() {
  await init();
  wire();
  await setArm($('arm').value);
  // Hooks for the browser tests (and for anyone scripting the page from the console).
  window.visor = { state, stepN, draw, setArm, ready: true };
  requestAnimationFrame(frame);
}

main().catch((e) => showError(`The demo failed to start: ${e.message || e}`));
