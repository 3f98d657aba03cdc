// The kirikomi studio page: the character shaded as `kirikomi preview` shades it, the band drawn live by the
// shader of kirikomi_highlight.js (the same module an integrator uses), controls built from the package's
// parameter table, and the server's refit / live checks / save.
//
// Contract (README "Studio"): URL parameters camera= (the --camera syntax) or view=, size=N, set=name=value
// (repeatable), ui=0; the canvas is #kirikomi-view; once the frame for those settings is drawn,
// document.documentElement.dataset.kirikomiReady = "1". Besides the contract: time=SECONDS poses the asset
// (its first glTF clip, its USD time samples, or the procedural turn and nod) before the view is placed.
import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { VRMLoaderPlugin } from '@pixiv/three-vrm';
import { KirikomiHighlightPlugin, BACKGROUND, linearToSrgb, headFrame } from './kirikomi_highlight.js';

const query = new URLSearchParams(location.search);
const TOKEN = query.get('token') || '';
const SHOW_UI = query.get('ui') !== '0';
const FOV = 30;

const canvas = document.getElementById('kirikomi-view');
const statusLine = document.getElementById('status');
const renderer = new THREE.WebGLRenderer({ canvas, antialias: false, preserveDrawingBuffer: true, alpha: false });
renderer.setPixelRatio(1);
renderer.outputColorSpace = THREE.SRGBColorSpace;
renderer.setClearColor(new THREE.Color().setRGB(...BACKGROUND.map(linearToSrgb), THREE.SRGBColorSpace));
const scene = new THREE.Scene();
const camera = new THREE.PerspectiveCamera(FOV, 1, 0.01, 100);
const controls = new OrbitControls(camera, canvas);
controls.enableDamping = false;
controls.addEventListener('change', () => { if (!applyingCamera) { sweepBox && (sweepBox.checked = false); } requestRender(); });

let state = null;           // the server's /api/state
let band = null;            // KirikomiHighlight of the loaded model
let gltf = null;
let model = null;           // the loaded scene root
let mixer = null;
let clips = [];
let playing = false;
let procedural = false;
let animTime = 0;
let settings = null;        // {params, sphere: {center, radius}}: what the page shows
let history = [];
let savedSettings = null;   // JSON of the settings as last saved (at first: as the page started)
let future = [];
let applyingCamera = false;
let sweepBox = null;
let sphereOverlay = null;
let overlayUntil = 0;
let pickMode = '';
// the hair and exclude marks Refit sends: the server's (--hair/--exclude, earlier refits) plus the clicks since,
// kept whole, so every Refit sends every mark and none made before is dropped
let marks = { hair: new Set(), exclude: new Set() };
let serverGone = false;
// what the address asked for that cannot be done: named, the defaults used instead, the page still usable
const addressProblems = [];
let checkTimer = null;
let needsRender = true;
let lastFrame = performance.now();

const SERVER_GONE = 'the studio server is gone (kirikomi studio was stopped?): nothing can be checked or saved. '
  + 'Your tuning is in the Parameters box: Copy parameters, save them as a file and pass it with --params FILE '
  + '(the sphere with --sphere), or start kirikomi studio again';
const api = async (path, body) => {
  let response;
  try {
    response = await fetch(path, {
      method: body === undefined ? 'GET' : 'POST',
      headers: { 'X-Kirikomi-Token': TOKEN, ...(body === undefined ? {} : { 'Content-Type': 'application/json' }) },
      body: body === undefined ? undefined : JSON.stringify(body),
    });
  } catch (error) {
    // fetch rejects only when no answer came at all: the server is not there any more
    if (settings) { serverGone = true; showExport(); setStatus(SERVER_GONE); }
    throw new Error(SERVER_GONE);
  }
  let data;
  try { data = await response.json(); } catch (error) { throw new Error(`${path}: the server answered ${response.status} without JSON`); }
  if (!response.ok) throw new Error(data.error || `${response.status}`);
  return data;
};

function setStatus(text) { statusLine.textContent = text; }
/** Text from the asset (part names, file names, findings) is untrusted: escape it before it goes into HTML. */
const esc = (text) => String(text).replace(/[&<>"']/g, (c) => ({ '&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;', "'": '&#39;' })[c]);
function requestRender() { needsRender = true; }
const clone = (v) => JSON.parse(JSON.stringify(v));

// ------------------------------------------------------------------------------------------------
// cameras: the reference renderer's named views and --camera syntax
// ------------------------------------------------------------------------------------------------
function restFrame() {
  const f = headFrame(state.frame.up, state.frame.forward);
  const g = [f.up[1] * f.forward[2] - f.up[2] * f.forward[1], f.up[2] * f.forward[0] - f.up[0] * f.forward[2],
    f.up[0] * f.forward[1] - f.up[1] * f.forward[0]];
  return { up: f.up, forward: f.forward, side: g };
}

/** render/camera.py orbit_camera: yaw from B towards G, pitch along A, framing 1.75 radii in half the height. */
function orbitCamera(yaw, pitch, fov = FOV) {
  // around the sphere and head frame where the head is now (at rest: the settings' sphere), as the CPU's views
  const posed = band ? band.posed() : null;
  const sphere = posed ? { center: posed.center, radius: posed.radius } : settings.sphere;
  const f = posed ? posed.frame : restFrame();
  const fr = { up: f.up, forward: f.forward, side: new THREE.Vector3(...f.up).cross(new THREE.Vector3(...f.forward)).toArray() };
  const dist = 1.75 * sphere.radius / Math.sin(THREE.MathUtils.degToRad(fov) / 2);
  const y = THREE.MathUtils.degToRad(yaw);
  const p = THREE.MathUtils.degToRad(pitch);
  const horizontal = [0, 1, 2].map((k) => Math.cos(y) * fr.forward[k] + Math.sin(y) * fr.side[k]);
  const direction = [0, 1, 2].map((k) => Math.cos(p) * horizontal[k] + Math.sin(p) * fr.up[k]);
  const up = [0, 1, 2].map((k) => -Math.sin(p) * horizontal[k] + Math.cos(p) * fr.up[k]);
  const c = sphere.center;
  return { eye: [0, 1, 2].map((k) => c[k] + dist * direction[k]), target: [...c], up, fov };
}

/** render/camera.py parse_camera: "eye=x,y,z target=x,y,z [up=x,y,z] [fov=deg]". */
function parseCamera(text) {
  const out = { up: state.world_up, fov: FOV };
  for (const item of text.trim().split(/\s+/)) {
    const [key, value] = [item.slice(0, item.indexOf('=')), item.slice(item.indexOf('=') + 1)];
    if (['eye', 'target', 'up'].includes(key)) {
      const v = value.split(',').map(Number);
      if (v.length !== 3 || v.some((x) => !Number.isFinite(x))) throw new Error(`camera ${key}='${value}' is not x,y,z`);
      out[key] = v;
    } else if (key === 'fov') {
      out.fov = Number(value);
      // Camera's own checks (render/camera.py): fov in [1, 170] degrees
      if (!Number.isFinite(out.fov) || out.fov < 1 || out.fov > 170) throw new Error(`camera fov='${value}' must lie in [1, 170] degrees`);
    } else if (key !== 'name') {
      throw new Error(`camera takes eye=, target=, up=, fov=; got '${item}'`);
    }
  }
  if (!out.eye || !out.target) throw new Error('camera needs eye=x,y,z and target=x,y,z');
  const look = out.eye.map((e, k) => out.target[k] - e);
  const length = Math.hypot(...look);
  if (!(length > 0)) throw new Error('camera eye= and target= are one point: it looks nowhere');
  const cross = [look[1] * out.up[2] - look[2] * out.up[1], look[2] * out.up[0] - look[0] * out.up[2], look[0] * out.up[1] - look[1] * out.up[0]];
  if (!(Math.hypot(...cross) > 1e-9 * length * Math.hypot(...out.up))) throw new Error('camera up= lies along the line of sight');
  return out;
}

function applyCamera(cam) {
  applyingCamera = true;
  camera.fov = cam.fov;
  camera.position.set(...cam.eye);
  camera.up.set(...cam.up);
  controls.target.set(...cam.target);
  camera.lookAt(controls.target);
  const dist = camera.position.distanceTo(controls.target);
  camera.near = Math.max(dist * 0.01, 1e-6);
  camera.far = dist * 100 + 10 * settings.sphere.radius;
  camera.updateProjectionMatrix();
  controls.update();
  // OrbitControls keeps its own up: restore the camera's exact look-at basis after its update
  camera.up.set(...cam.up);
  camera.position.set(...cam.eye);
  camera.lookAt(controls.target);
  camera.updateMatrixWorld();
  applyingCamera = false;
  requestRender();
}

/** The named views, name -> [yaw, pitch] in degrees: render/camera.py's table, from the server's state. */
const namedViews = () => ({ ...state.views.thesis, ...state.views.extra });

function showView(name) {
  const views = namedViews();
  if (!views[name]) throw new Error(`unknown view '${name}'; known: ${Object.keys(views).join(', ')}`);
  const [yaw, pitch] = views[name];
  applyCamera(orbitCamera(yaw, pitch));
}

// ------------------------------------------------------------------------------------------------
// loading
// ------------------------------------------------------------------------------------------------
async function loadModel() {
  const loader = new GLTFLoader();
  loader.register((parser) => new KirikomiHighlightPlugin(parser));
  const isVrm = state.model.includes('.vrm');
  if (isVrm) loader.register((parser) => new VRMLoaderPlugin(parser));
  try {
    return await loader.loadAsync(state.model);
  } catch (error) {
    if (!isVrm) throw error;
    // a VRM three-vrm cannot read (old or minimal meta) is still a glTF: draw it as one
    const plain = new GLTFLoader();
    plain.register((parser) => new KirikomiHighlightPlugin(parser));
    return await plain.loadAsync(state.model);
  }
}

async function installModel() {
  if (model) {
    scene.remove(model);
    model.traverse((object) => { if (object.isMesh) { object.geometry.dispose(); object.material.dispose(); } });
  }
  gltf = await loadModel();
  model = gltf.scene;
  restGeometry = new Map(); // a fresh model is at rest
  poseGeneration += 1;
  band = gltf.userData.kirikomi;
  if (!band) throw new Error('the model has no KIRIKOMI_hair_highlight extension');
  scene.add(model);
  model.updateMatrixWorld(true);
  band.captureRest();
  band.usePreviewShading(model);
  model.traverse((object) => { if (object.isMesh) object.frustumCulled = false; }); // posed by animation
  mixer = null;
  clips = gltf.animations || [];
  if (clips.length) mixer = new THREE.AnimationMixer(model);
  procedural = false;
  buildAnimationControls();
  band.setSphere(settings.sphere.center, settings.sphere.radius);
  band.setParams(settings.params, settings.params.effects);
  // no hair chosen yet: the model's hair is a stand-in for the fit, so no band is drawn on it
  band.enabled = !state.no_hair;
  buildSphereOverlay();
}

// ------------------------------------------------------------------------------------------------
// settings, undo and redo
// ------------------------------------------------------------------------------------------------
function applySettings() {
  band.setParams(settings.params, settings.params.effects);
  band.setSphere(settings.sphere.center, settings.sphere.radius);
  updateSphereOverlay();
  refreshControls();
  refreshExport();
  requestRender();
}

/** Commit the current settings as one undo step (called when a drag or an edit ends). */
function commit() {
  const last = history[history.length - 1];
  if (last && JSON.stringify(last) === JSON.stringify(settings)) return;
  history.push(clone(settings));
  future = [];
  updateUndoButtons();
  refreshExport();
  scheduleCheck();
}

function undo() {
  if (history.length < 2) return;
  future.push(history.pop());
  settings = clone(history[history.length - 1]);
  applySettings();
  updateUndoButtons();
}

function redo() {
  if (!future.length) return;
  history.push(future.pop());
  settings = clone(history[history.length - 1]);
  applySettings();
  updateUndoButtons();
}

/** Whether an element takes typed text (and so has the browser's own undo): not sliders, boxes or buttons. */
function editsText(element) {
  if (!element || !element.tagName) return false;
  if (element.isContentEditable || element.tagName === 'TEXTAREA') return true;
  return element.tagName === 'INPUT' && !['range', 'checkbox', 'radio', 'button', 'submit', 'reset', 'color', 'file', 'image'].includes(element.type);
}

/**
 * Whether Ctrl+Z belongs to a field's own undo: while its text is being typed. Once Enter or leaving the field
 * committed it (`data-committed`, cleared by the next keystroke), Ctrl+Z is the page's undo again.
 */
const fieldOwnsUndo = (element) => editsText(element) && element.dataset.committed !== '1';
function trackCommitted(field) {
  field.addEventListener('input', () => { delete field.dataset.committed; });
  field.addEventListener('change', () => { field.dataset.committed = '1'; });
}

/** Whether the settings differ from what was last saved (or loaded, before any Save). */
const unsaved = () => savedSettings !== null && JSON.stringify(settings) !== savedSettings;

function updateUndoButtons() {
  if (!SHOW_UI) return;
  document.getElementById('undo').disabled = history.length < 2;
  document.getElementById('redo').disabled = !future.length;
}

// ------------------------------------------------------------------------------------------------
// controls built from the parameter table
// ------------------------------------------------------------------------------------------------
// one refresher per control, by id, so rebuilt controls (the sphere's after a refit) replace their old ones
const refreshers = new Map();
function refreshControls() { for (const r of refreshers.values()) r(); }

function decimals(step) { return Math.max(0, Math.ceil(-Math.log10(step))); }
/** A value as the messages show it: at most 6 significant digits, a minus sign for negatives. */
const fmt = (v) => String(Number(Number(v).toPrecision(6))).replace('-', '−');

/**
 * A slider and a number field for one value. The slider's positions are whole steps from `origin` (default:
 * `min`), so a value that is not a round number, such as the fitted radius, is itself a position: the thumb sits
 * on it and a step away and back returns to it exactly. With an origin the slider counts steps (its own min, max
 * and value are step counts); without, it holds the value itself.
 */
function numberControl(parent, { id, label, symbol, help, min, max, step, origin, limits, rule, get, set, reset }) {
  // the field takes `limits` ([lo, hi], null: unbounded; default the slider's range): the parameter's real range,
  // which may be wider than the slider's; `rule(v)` -> [value, why] is a rule across values (j <= i)
  const [lowest, highest] = limits || [min, max];
  const counted = origin !== undefined;
  const [lo, hi, by] = counted ? [Math.ceil((min - origin) / step - 1e-9), Math.floor((max - origin) / step + 1e-9), 1] : [min, max, step];
  const fromSlider = (position) => (counted ? origin + position * step : position);
  const toSlider = (value) => (counted ? Math.round((value - origin) / step) : value);
  const row = document.createElement('div');
  row.className = 'param';
  row.innerHTML = `<label for="${id}" title="${help}">${label}${symbol ? `<span class="sym">${symbol}</span>` : ''}</label>`
    + `<input type="range" id="${id}" min="${lo}" max="${hi}" step="${by}">`
    // the field's spinner steps on the slider's grid: its step base is min, else its value attribute
    + `<input type="number" id="${id}-value" ${counted ? `value="${origin}"` : `min="${min}" max="${max}"`} step="${step}">`
    + `<button class="reset" title="reset to the default">↺</button><div class="help">${help}</div>`
    + `<div class="field-error note bad" id="${id}-error" role="alert"></div>`;
  parent.appendChild(row);
  const slider = row.querySelector('input[type=range]');
  const field = row.querySelector('input[type=number]');
  const error = row.querySelector('.field-error');
  const say = (text) => { error.textContent = text; if (text) setStatus(text); field.toggleAttribute('aria-invalid', !!text); };
  const ruled = (v) => (rule ? rule(v) : [v, '']);
  // the slider shows the nearest position; only the user's own move of it changes the value
  const show = () => { const v = get(); slider.value = toSlider(v); field.value = Number(v).toFixed(decimals(step)); };
  slider.addEventListener('input', () => {
    const [v, why] = ruled(fromSlider(Number(slider.value)));
    set(v); say(why); field.value = v.toFixed(decimals(step)); requestRender();
  });
  slider.addEventListener('change', commit);
  trackCommitted(field);
  field.addEventListener('change', () => {
    // an empty field (cleared, or text a number field cannot read) keeps the value: nothing was asked for
    if (field.value.trim() === '' || !Number.isFinite(Number(field.value))) {
      show();
      say(`${label}${symbol ? ` ${symbol}` : ''}: the field was empty or not a number; kept ${fmt(get())}`);
      return;
    }
    const typed = Number(field.value);
    let v = typed;
    let why = '';
    if (lowest !== null && lowest !== undefined && v < lowest) { v = lowest; why = `${fmt(typed)} is below the minimum ${fmt(lowest)}`; }
    if (highest !== null && highest !== undefined && v > highest) { v = highest; why = `${fmt(typed)} is above the maximum ${fmt(highest)}`; }
    const [after, ruleWhy] = ruled(v);
    if (ruleWhy) why = ruleWhy;
    set(after); show(); requestRender(); commit();
    say(why ? `${label}${symbol ? ` ${symbol}` : ''} set to ${fmt(after)}: ${why}` : '');
  });
  row.querySelector('.reset').addEventListener('click', () => { reset(); say(''); show(); requestRender(); commit(); });
  refreshers.set(id, show);
  show();
  return slider;
}

function buildParamControls() {
  const box = document.getElementById('params');
  box.innerHTML = '';
  for (const p of state.parameters) {
    if (p.kind === 'number') {
      const [lo, hi] = p.ui_range || [p.minimum, p.maximum];
      const slider = lo !== p.minimum || hi !== p.maximum ? ` (the slider ${fmt(lo)}…${fmt(hi)}; type a value beyond it)` : '';
      numberControl(box, {
        id: `param-${p.name}`, label: p.name, symbol: p.symbol, min: lo, max: hi, step: p.ui_step,
        limits: [p.minimum, p.maximum], rule: (v) => limitsRule(p.name, v),
        help: `${p.help}${p.equation ? ` (eq ${p.equation})` : ''}; range ${p.minimum === null ? '−∞' : fmt(p.minimum)}…${p.maximum === null ? '∞' : fmt(p.maximum)}${slider}, default ${p.default}`,
        get: () => settings.params[p.name],
        set: (v) => { settings.params[p.name] = v; band.setParams(settings.params); },
        reset: () => { settings.params[p.name] = p.default; band.setParams(settings.params); },
      });
    } else if (p.kind === 'choice') {
      const row = document.createElement('div');
      row.className = 'param';
      row.innerHTML = `<label for="param-${p.name}" title="${p.help}">${p.name}</label><select id="param-${p.name}">`
        + p.choices.map((c) => `<option value="${c}">${c}</option>`).join('') + `</select><button class="reset" title="reset to the default">↺</button><div class="help">${p.help}</div>`;
      box.appendChild(row);
      const select = row.querySelector('select');
      select.addEventListener('change', () => { settings.params[p.name] = select.value; band.setParams(settings.params); requestRender(); commit(); });
      row.querySelector('.reset').addEventListener('click', () => { settings.params[p.name] = p.default; band.setParams(settings.params); refreshControls(); requestRender(); commit(); });
      refreshers.set(p.name, () => { select.value = settings.params[p.name]; });
    } else if (p.kind === 'names') {
      const row = document.createElement('div');
      row.className = 'param';
      const known = p.default;
      row.innerHTML = `<label title="${p.help}">${p.name}</label><div style="grid-column: 2 / span 3">`
        + known.map((c) => `<label><input type="checkbox" value="${c}"> ${c}</label> `).join('') + `</div><div class="help">${p.help}</div>`;
      box.appendChild(row);
      const boxes = [...row.querySelectorAll('input')];
      for (const b of boxes) {
        b.addEventListener('change', () => {
          settings.params.effects = boxes.filter((x) => x.checked).map((x) => x.value);
          band.setParams(settings.params, settings.params.effects); requestRender(); commit();
        });
      }
      refreshers.set(p.name, () => { for (const b of boxes) b.checked = settings.params.effects.includes(b.value); });
    } else if (p.kind === 'color') {
      buildColorControl(p);
    }
  }
}

/** The one rule across parameters (parameters._check_limits): j <= i, kept while dragging either: [value, why]. */
function limitsRule(name, value) {
  const { lower_limit: lower, upper_limit: upper } = settings.params;
  if (name === 'upper_limit' && value < lower) return [lower, `upper_limit i must be ≥ lower_limit j (${fmt(lower)}); ${fmt(value)} is below it`];
  if (name === 'lower_limit' && value > upper) return [upper, `lower_limit j must be ≤ upper_limit i (${fmt(upper)}); ${fmt(value)} is above it`];
  return [value, ''];
}

// colour circle: hue and saturation on a disc, value on a slider, a hex field (sRGB); the band colour is linear
function hsvToRgb(h, s, v) {
  const f = (n) => { const k = (n + h / 60) % 6; return v - v * s * Math.max(0, Math.min(k, 4 - k, 1)); };
  return [f(5), f(3), f(1)];
}
function rgbToHsv([r, g, b]) {
  const max = Math.max(r, g, b); const min = Math.min(r, g, b); const d = max - min;
  let h = 0;
  if (d > 0) h = max === r ? 60 * (((g - b) / d) % 6) : max === g ? 60 * ((b - r) / d + 2) : 60 * ((r - g) / d + 4);
  return [(h + 360) % 360, max > 0 ? d / max : 0, max];
}
const srgbToLinear = (c) => (c <= 0.04045 ? c / 12.92 : ((c + 0.055) / 1.055) ** 2.4);
/** 'ffd700', '#FFD700', 'fff' or '#fff' -> sRGB [r, g, b] in 0..1; null for anything else. */
function parseHex(text) {
  const m = /^#?([0-9a-f]{3}|[0-9a-f]{6})$/i.exec(text.trim());
  if (!m) return null;
  const digits = m[1].length === 3 ? [...m[1]].map((c) => c + c).join('') : m[1];
  return [0, 2, 4].map((k) => parseInt(digits.slice(k, k + 2), 16) / 255);
}
const toHex = (linear) => '#' + linear.map((c) => Math.round(linearToSrgb(c) * 255).toString(16).padStart(2, '0')).join('');

function buildColorControl(p) {
  const box = document.getElementById('color-control');
  const size = 120;
  box.innerHTML = `<div class="param"><label title="${p.help}">color</label><span class="note" style="grid-column: 2 / span 3">${p.help}</span></div>`
    + `<div class="color"><canvas id="color-wheel" width="${size}" height="${size}" title="hue (angle) and saturation (radius)"></canvas>`
    + `<div><div class="swatch" id="color-swatch"></div><div class="row">value <input type="range" id="color-value" min="0" max="1" step="0.005"></div>`
    + `<div class="row">hex (sRGB) <input type="text" id="color-hex" maxlength="24" spellcheck="false" aria-describedby="color-hex-error"></div>`
    + `<div id="color-hex-error" class="note bad" role="alert"></div>`
    + `<button class="reset" id="color-reset" title="the colour derived from the hair (color=auto)">↺ auto</button></div></div>`;
  const wheel = box.querySelector('#color-wheel');
  const ctx = wheel.getContext('2d');
  const valueSlider = box.querySelector('#color-value');
  const hex = box.querySelector('#color-hex');
  const swatch = box.querySelector('#color-swatch');
  let hsv = rgbToHsv(settings.params.color.map(linearToSrgb));
  const draw = () => {
    const img = ctx.createImageData(size, size);
    for (let y = 0; y < size; y++) {
      for (let x = 0; x < size; x++) {
        const dx = (x + 0.5) / size * 2 - 1; const dy = (y + 0.5) / size * 2 - 1;
        const r = Math.hypot(dx, dy);
        const i = (y * size + x) * 4;
        if (r > 1) { img.data[i + 3] = 0; continue; }
        const rgb = hsvToRgb((Math.atan2(dy, dx) * 180 / Math.PI + 360) % 360, r, hsv[2]);
        img.data[i] = rgb[0] * 255; img.data[i + 1] = rgb[1] * 255; img.data[i + 2] = rgb[2] * 255; img.data[i + 3] = 255;
      }
    }
    ctx.putImageData(img, 0, 0);
    const a = hsv[0] * Math.PI / 180;
    ctx.beginPath();
    ctx.arc((1 + Math.cos(a) * hsv[1]) * size / 2, (1 + Math.sin(a) * hsv[1]) * size / 2, 5, 0, 2 * Math.PI);
    ctx.strokeStyle = hsv[2] > 0.5 ? '#000' : '#fff';
    ctx.lineWidth = 2;
    ctx.stroke();
  };
  const setFromHsv = () => {
    settings.params.color = hsvToRgb(...hsv).map(srgbToLinear);
    band.setParams(settings.params);
    show(false);
    requestRender();
  };
  trackCommitted(hex);
  const hexError = box.querySelector('#color-hex-error');
  const show = (fromSettings = true) => {
    hexError.textContent = '';
    hex.removeAttribute('aria-invalid');
    if (fromSettings) hsv = rgbToHsv(settings.params.color.map(linearToSrgb));
    valueSlider.value = hsv[2];
    hex.value = toHex(settings.params.color);
    swatch.style.background = hex.value;
    draw();
  };
  let dragging = false;
  const pick = (event) => {
    const rect = wheel.getBoundingClientRect();
    const dx = (event.clientX - rect.left) / rect.width * 2 - 1;
    const dy = (event.clientY - rect.top) / rect.height * 2 - 1;
    hsv = [(Math.atan2(dy, dx) * 180 / Math.PI + 360) % 360, Math.min(Math.hypot(dx, dy), 1), hsv[2]];
    setFromHsv();
  };
  wheel.addEventListener('pointerdown', (e) => { dragging = true; wheel.setPointerCapture(e.pointerId); pick(e); });
  wheel.addEventListener('pointermove', (e) => { if (dragging) pick(e); });
  wheel.addEventListener('pointerup', () => { dragging = false; commit(); });
  valueSlider.addEventListener('input', () => { hsv[2] = Number(valueSlider.value); setFromHsv(); });
  valueSlider.addEventListener('change', commit);
  hex.addEventListener('change', () => {
    const srgb = parseHex(hex.value);
    if (!srgb) {
      // keep what was typed, so it can be corrected; the colour stays as it was
      hexError.textContent = `'${hex.value.trim()}' is not a colour: type 6 or 3 hex digits, with or without '#' (ffd700, #FFF)`;
      hex.setAttribute('aria-invalid', 'true');
      return;
    }
    settings.params.color = srgb.map(srgbToLinear);
    band.setParams(settings.params); show(); requestRender(); commit();
  });
  box.querySelector('#color-reset').addEventListener('click', () => {
    // the default 'auto' is the colour the server derived from the hair (parameters.py: the formula)
    settings.params.color = p.default === 'auto' ? [...state.auto_color] : [...p.default];
    band.setParams(settings.params); show(); requestRender(); commit();
  });
  refreshers.set('color', () => show(true));
  show();
}

// sphere: centre as offsets along G, A, B from the fitted centre (world units), radius
function buildSphereControls() {
  const box = document.getElementById('sphere');
  box.innerHTML = '';
  const fitted = state.fitted_sphere;
  const r = fitted.radius;
  const axes = [['side', 'G', 'centre along G = A × B (the head\'s side)'], ['up', 'A', 'centre along A (head up)'],
    ['forward', 'B', 'centre along B (head forward)']];
  const fr = restFrame();
  const offset = (axis) => [0, 1, 2].reduce((s, k) => s + (settings.sphere.center[k] - fitted.center[k]) * fr[axis][k], 0);
  const step = Number((r / 200).toPrecision(1));
  // an offset within rounding of a slider position is that position, so the fitted centre (all three at 0)
  // comes back exactly, not a rounding error away, once every slider is back at 0
  const snap = (o) => { const n = Math.round(o / step); return Math.abs(o - n * step) < 1e-9 * step ? n * step : o; };
  // the centre from its three offsets: moving one slider changes that offset and no other
  const setOffset = (axis, value) => {
    const offsets = Object.fromEntries(axes.map(([a]) => [a, a === axis ? value : snap(offset(a))]));
    settings.sphere.center = fitted.center.map((c, k) => c + axes.reduce((s, [a]) => s + offsets[a] * fr[a][k], 0));
    band.setSphere(settings.sphere.center, settings.sphere.radius);
  };
  for (const [axis, symbol, help] of axes) {
    numberControl(box, {
      id: `sphere-${axis}`, label: 'centre', symbol, help: `${help}, world units from the fitted centre; range ${fmt(-r)}…${fmt(r)}`,
      min: -r, max: r, step, origin: 0, get: () => offset(axis),
      set: (v) => { setOffset(axis, v); showOverlayBriefly(); },
      reset: () => setOffset(axis, 0),
    });
  }
  numberControl(box, {
    id: 'sphere-radius', label: 'radius', symbol: '', help: `the highlight sphere's radius, world units of the asset; range ${fmt(r * 0.5)}…${fmt(r * 1.6)} (0.5–1.6 × the fitted radius; --sphere sets any)`,
    min: r * 0.5, max: r * 1.6, step, origin: r, get: () => settings.sphere.radius,
    set: (v) => { settings.sphere.radius = v; band.setSphere(settings.sphere.center, v); showOverlayBriefly(); },
    reset: () => { settings.sphere.radius = r; band.setSphere(settings.sphere.center, r); },
  });
}

function buildSphereOverlay() {
  if (sphereOverlay) scene.remove(sphereOverlay);
  const geometry = new THREE.WireframeGeometry(new THREE.SphereGeometry(1, 24, 16));
  sphereOverlay = new THREE.LineSegments(geometry, new THREE.LineBasicMaterial({ color: 0xffd24a, transparent: true, opacity: 0.55, depthTest: false }));
  sphereOverlay.visible = false;
  sphereOverlay.renderOrder = 10;
  scene.add(sphereOverlay);
  updateSphereOverlay();
}

function updateSphereOverlay() {
  if (!sphereOverlay || !band) return;
  const posed = band.posed();
  sphereOverlay.position.set(...posed.center);
  sphereOverlay.scale.setScalar(posed.radius);
  const f = posed.frame;
  const g = new THREE.Vector3(...f.up).cross(new THREE.Vector3(...f.forward));
  sphereOverlay.quaternion.setFromRotationMatrix(new THREE.Matrix4().makeBasis(g, new THREE.Vector3(...f.up), new THREE.Vector3(...f.forward)));
  const always = SHOW_UI && document.getElementById('show-sphere').checked;
  sphereOverlay.visible = always || performance.now() < overlayUntil;
}

function showOverlayBriefly() { overlayUntil = performance.now() + 1500; }

// ------------------------------------------------------------------------------------------------
// animation: the asset's clips, else a procedural head turn and nod about the sphere centre
// ------------------------------------------------------------------------------------------------
function buildAnimationControls() {
  if (!SHOW_UI) return;
  const select = document.getElementById('clip');
  const usd = state.usd_animation;
  select.innerHTML = clips.map((c, k) => `<option value="${k}">${esc(c.name || `clip ${k}`)} (${c.duration.toFixed(2)} s)</option>`).join('')
    + (usd ? `<option value="usd">USD time samples (${usd.start.toFixed(2)}–${usd.end.toFixed(2)} s, sampled by the server)</option>` : '')
    + '<option value="procedural">procedural head turn and nod</option>';
  select.value = String(defaultClip());
  const time = document.getElementById('time');
  const duration = () => (select.value === 'procedural' ? 8 : select.value === 'usd' ? usd.end : clips[Number(select.value)].duration);
  time.min = select.value === 'usd' ? usd.start : 0;
  time.max = duration();
  select.onchange = () => { time.min = select.value === 'usd' ? usd.start : 0; time.max = duration(); setTime(Number(time.min)); };
}

function defaultClip() { return clips.length ? 0 : state.usd_animation ? 'usd' : 'procedural'; }

function currentClip() {
  if (!SHOW_UI) return defaultClip();
  const v = document.getElementById('clip').value;
  return v === 'procedural' || v === 'usd' ? v : Number(v);
}

// USD time samples and UsdSkel: the server poses the asset at a time as `kirikomi preview --time` does
let poseBusy = null;
let poseWanted = null;
// bumped whenever the USD pose is left: an answer the server sends after that is for a pose no longer shown
let poseGeneration = 0;
// mesh -> {position, normal}: copies of the vertex data as loaded, taken before a USD pose first overwrites it
let restGeometry = new Map();
function usdPose(t) {
  poseWanted = t;
  if (!poseBusy) {
    poseBusy = (async () => {
      try {
        while (poseWanted !== null) {
          const want = poseWanted;
          const generation = poseGeneration;
          poseWanted = null;
          const pose = await api('/api/pose', { time: want });
          if (generation === poseGeneration) applyPose(pose);
        }
      } catch (error) { setStatus(`pose: ${error.message}`); } finally { poseBusy = null; }
    })();
  }
  return poseBusy;
}

function decodeFloats(text) {
  const bytes = Uint8Array.from(atob(text), (c) => c.charCodeAt(0));
  return new Float32Array(bytes.buffer);
}

function applyPose(pose) {
  model.traverse((object) => {
    const ref = gltf.parser.associations.get(object);
    if (!object.isMesh || !ref || ref.meshes === undefined || !pose.parts[ref.meshes]) return;
    const part = pose.parts[ref.meshes];
    if (!restGeometry.has(object)) {
      restGeometry.set(object, Object.fromEntries(['position', 'normal'].map((name) => [name, object.geometry.getAttribute(name).array.slice()])));
    }
    for (const [name, data] of [['position', part.positions], ['normal', part.normals]]) {
      const attribute = object.geometry.getAttribute(name);
      attribute.array.set(decodeFloats(data));
      attribute.needsUpdate = true;
    }
    object.geometry.computeBoundingSphere();
  });
  band.motion = new THREE.Matrix4().fromArray(pose.motion);
  requestRender();
}

/** Leave the USD pose: the vertex data as loaded and the head's rest, and drop any pose still on its way. */
function restoreRestGeometry() {
  poseGeneration += 1;
  poseWanted = null;
  band.motion = null;
  for (const [object, arrays] of restGeometry) {
    for (const [name, array] of Object.entries(arrays)) {
      const attribute = object.geometry.getAttribute(name);
      attribute.array.set(array);
      attribute.needsUpdate = true;
    }
    object.geometry.computeBoundingSphere();
  }
  restGeometry = new Map();
  requestRender();
}

function setTime(t) {
  animTime = t;
  const which = currentClip();
  let done = Promise.resolve();
  // leave whatever posed the character before: each kind of animation starts from the rest pose
  if (which !== 'usd') restoreRestGeometry();
  if (which !== 'procedural' && procedural) {
    model.matrixAutoUpdate = true;
    model.matrix.identity();
    procedural = false;
  }
  if (typeof which !== 'number' && mixer) mixer.stopAllAction();
  if (which === 'usd') {
    done = usdPose(t);
  } else if (which === 'procedural') {
    procedural = true;
    const c = new THREE.Vector3(...state.fitted_sphere.center);
    const fr = restFrame();
    const yaw = THREE.MathUtils.degToRad(25) * Math.sin(2 * Math.PI * t / 4);
    const nod = THREE.MathUtils.degToRad(12) * Math.sin(2 * Math.PI * t / 2.7);
    const m = new THREE.Matrix4().makeTranslation(c.x, c.y, c.z)
      .multiply(new THREE.Matrix4().makeRotationAxis(new THREE.Vector3(...fr.up), yaw))
      .multiply(new THREE.Matrix4().makeRotationAxis(new THREE.Vector3(...fr.side), nod))
      .multiply(new THREE.Matrix4().makeTranslation(-c.x, -c.y, -c.z));
    model.matrixAutoUpdate = false;
    model.matrix.copy(m);
  } else {
    mixer.stopAllAction();
    const action = mixer.clipAction(clips[which]);
    action.play();
    mixer.setTime(t);
  }
  model.updateMatrixWorld(true);
  if (SHOW_UI) {
    document.getElementById('time').value = t;
    document.getElementById('time-readout').textContent = `${t.toFixed(2)} s`;
  }
  requestRender();
  return done;
}

// ------------------------------------------------------------------------------------------------
// parts: click to mark hair or excluded, then refit on the server
// ------------------------------------------------------------------------------------------------
/** The marks as the server holds them (its --hair/--exclude overrides): where every Refit starts from. */
function marksFromState() { marks = { hair: new Set(state.hair_override), exclude: new Set(state.exclude_override) }; }

const markOf = (sets, name) => (sets.exclude.has(name) ? 'excluded' : sets.hair.has(name) ? 'hair' : '');

/** The part list: each part as the server uses it now, and where a mark not yet refitted will change it. */
function buildParts() {
  const list = document.getElementById('parts');
  list.innerHTML = '';
  const applied = { hair: new Set(state.hair_override), exclude: new Set(state.exclude_override) };
  for (const p of state.parts) {
    const li = document.createElement('li');
    const used = p.excluded ? 'excluded' : p.role;
    const wanted = markOf(marks, p.name);
    const pending = wanted !== markOf(applied, p.name);
    li.className = pending ? `${wanted || 'unmarked'} marked` : used;
    li.dataset.part = p.name;
    li.innerHTML = `<span>${esc(p.name)}</span><span class="note">${used}${pending ? ` → ${wanted ? `marked ${wanted}` : 'unmarked'}, press Refit` : ''} · ${p.triangles} tris</span>`;
    li.title = 'click to cycle: marked hair / marked excluded / unmarked';
    li.addEventListener('click', () => {
      if (marks.hair.has(p.name)) { marks.hair.delete(p.name); marks.exclude.add(p.name); } else if (marks.exclude.has(p.name)) { marks.exclude.delete(p.name); } else { marks.hair.add(p.name); }
      buildParts();
    });
    list.appendChild(li);
  }
}

/** What Refit sends: every mark. Marking a part hair names the hair by hand (--hair); the first time, the hair
 * found by detection stays hair with it (unless excluded), so marking one more strand does not drop the rest. */
function refitSets() {
  const exclude = [...marks.exclude];
  if (!marks.hair.size) return { hair: [], exclude };
  const detected = state.hair_override.length ? [] : state.parts.filter((p) => p.role === 'hair').map((p) => p.name);
  return { hair: [...new Set([...detected, ...marks.hair])].filter((name) => !marks.exclude.has(name)), exclude };
}

const hairSummary = () => {
  const hair = state.parts.filter((p) => p.role === 'hair').map((p) => p.name);
  const excluded = state.parts.filter((p) => p.excluded).map((p) => p.name);
  return (hair.length ? `${hair.join(', ')} as hair` : 'no hair')
    + (excluded.length ? `; excluded: ${excluded.join(', ')}` : '');
};

const raycaster = new THREE.Raycaster();
let downAt = null;
canvas.addEventListener('pointerdown', (e) => { downAt = [e.clientX, e.clientY]; });
canvas.addEventListener('pointerup', async (e) => {
  if (!pickMode || !downAt || Math.hypot(e.clientX - downAt[0], e.clientY - downAt[1]) > 4) return;
  const rect = canvas.getBoundingClientRect();
  const ndc = new THREE.Vector2((e.clientX - rect.left) / rect.width * 2 - 1, 1 - (e.clientY - rect.top) / rect.height * 2);
  raycaster.setFromCamera(ndc, camera);
  const hit = raycaster.intersectObject(model, true).find((h) => h.object.isMesh);
  if (!hit) return;
  const ref = gltf.parser.associations.get(hit.object);
  if (!ref || ref.meshes === undefined) return;
  try {
    const { part } = await api('/api/pick', { mesh: ref.meshes, primitive: ref.primitives ?? 0, face: hit.faceIndex ?? 0 });
    marks[pickMode].add(part);
    marks[pickMode === 'hair' ? 'exclude' : 'hair'].delete(part);
    buildParts();
    setStatus(`marked ${part} as ${pickMode}; press Refit`);
  } catch (error) { setStatus(`pick: ${error.message}`); }
});

async function refit() {
  setStatus('refitting…');
  try {
    const handSet = JSON.stringify(settings.sphere) !== JSON.stringify(state.fitted_sphere);
    state = await api('/api/refit', refitSets());
    settings.sphere = clone(state.sphere);
    await installModel();
    buildSphereControls();
    marksFromState();
    buildParts();
    applySettings();
    commit(); // one undo step: Undo puts the sphere back as it was (the hair and exclusions stay as refitted)
    // the checks shown were of the setup before the refit ('no hair chosen yet' stayed after one): redone
    if (SHOW_UI) {
      ++checkSerial;
      document.getElementById('checks').innerHTML = '<span class="note">the hair changed: check again</span>';
      scheduleCheck();
    }
    setStatus(`refitted: ${hairSummary()}; ${state.fit_method}`
      + (handSet ? '. The sphere is the new fit: your radius and centre offsets were replaced (Undo puts them back; the hair and exclusions stay)' : ''));
  } catch (error) { setStatus(`refit: ${error.message}`); }
}

// ------------------------------------------------------------------------------------------------
// live checks and save
// ------------------------------------------------------------------------------------------------
function scheduleCheck() {
  if (!SHOW_UI || !document.getElementById('auto-check').checked) return;
  clearTimeout(checkTimer);
  checkTimer = setTimeout(runChecks, 900);
}

let checkSerial = 0;
async function runChecks() {
  const box = document.getElementById('checks');
  const serial = ++checkSerial;
  box.innerHTML = '<span class="note">checking…</span>';
  try {
    const result = await api('/api/validate', settings);
    if (serial !== checkSerial) return;
    const findings = result.findings.filter((f) => f.severity !== 'info');
    box.innerHTML = `<div class="${esc(result.status)}">${esc(result.status)}</div>`
      + (result.failing_views.length ? `<div>failing views: ${result.failing_views.map((v) => `<button class="view-link" data-view="${esc(v)}">${esc(v)}</button>`).join(' ')}</div>` : '')
      + `<ul>${findings.map((f) => `<li class="${esc(f.severity)}"><b>${esc(f.rule)}</b>: ${esc(f.message)}</li>`).join('')}</ul>`;
    for (const b of box.querySelectorAll('.view-link')) {
      b.addEventListener('click', () => {
        if (sweepBox) sweepBox.checked = false;
        showNamedOrSweepView(b.dataset.view);
        for (const other of box.querySelectorAll('.view-link')) other.classList.toggle('active', other === b);
        setStatus(`showing the failing view ${b.dataset.view}`);
      });
    }
  } catch (error) {
    if (serial === checkSerial) box.innerHTML = `<div class="error">could not check: ${esc(error.message)}</div>`;
  }
}

function showNamedOrSweepView(name) {
  if (namedViews()[name]) { showView(name); return; }
  const m = /^yaw([+-]\d+)_pitch([+-]\d+)$/.exec(name);
  if (m) applyCamera(orbitCamera(Number(m[1]), Number(m[2])));
}

async function save() {
  const out = document.getElementById('save-result');
  out.textContent = 'saving…';
  try {
    const sent = JSON.stringify(settings);
    const result = await api('/api/save', settings);
    savedSettings = sent;
    const f = result.files;
    out.textContent = `wrote ${result.out_dir}: ${[f.layer, f.geometry, ...(f.textures || []), f.params, f.studio, f.gltf, ...(f.masks || [])].filter(Boolean).join(', ')}`;
  } catch (error) { out.textContent = `save failed: ${error.message}`; }
}

// ------------------------------------------------------------------------------------------------
// the frame loop: draw only when something changed (or while animating)
// ------------------------------------------------------------------------------------------------
let sweepPhase = 0;
function frame(now) {
  const dt = Math.min((now - lastFrame) / 1000, 0.1);
  lastFrame = now;
  if (playing && !poseBusy) {
    const min = SHOW_UI ? Number(document.getElementById('time').min) : 0;
    const max = SHOW_UI ? Number(document.getElementById('time').max) : 1;
    setTime(min + ((animTime - min + dt) % Math.max(max - min, 1e-6)));
  }
  if (sweepBox && sweepBox.checked) {
    sweepPhase += dt;
    applyCamera(orbitCamera(180 * Math.sin(2 * Math.PI * sweepPhase / 12), 30 * Math.sin(2 * Math.PI * sweepPhase / 5)));
  }
  if (sphereOverlay && sphereOverlay.visible !== (SHOW_UI && (document.getElementById('show-sphere').checked || now < overlayUntil))) needsRender = true;
  if (needsRender && band) {
    needsRender = false;
    draw();
  }
  requestAnimationFrame(frame);
}

function draw() {
  const terms = band.update(camera, renderer);
  updateSphereOverlay();
  renderer.render(scene, camera);
  if (SHOW_UI) {
    const e = camera.position;
    document.getElementById('camera-readout').textContent = `eye=${e.x.toFixed(4)},${e.y.toFixed(4)},${e.z.toFixed(4)} `
      + `target=${controls.target.toArray().map((v) => v.toFixed(4)).join(',')}  f=${terms.f.toFixed(3)} m=${terms.m.toFixed(3)} k=${terms.k.toFixed(3)}`;
  }
  return terms;
}

// for tests and scripts: draw now and give the per-view terms
window.kirikomi = {
  get band() { return band; },
  get scene() { return scene; },
  get renderer() { return renderer; },
  get settings() { return clone(settings); },
  get history() { return history.length; },
  get unsaved() { return unsaved(); },
  draw: () => draw(),
  /** Draw one frame and wait for the GPU to finish it (a one-pixel read): milliseconds, for the benchmark. */
  frameMs: () => {
    const gl = renderer.getContext();
    const t0 = performance.now();
    draw();
    gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, new Uint8Array(4));
    return performance.now() - t0;
  },
  undo, redo,
  setTime,
  applyCamera: (cam) => applyCamera(cam),
  orbitCamera,
};

// ------------------------------------------------------------------------------------------------
// the tuning as the command line takes it: when the server is gone, this is how the work gets out
// ------------------------------------------------------------------------------------------------
const shellWord = (text) => (/^[\w.,:/+-]+$/.test(text) ? text : `'${String(text).replace(/'/g, "'\\''")}'`);
function exportOptions() {
  const s = settings.sphere;
  return [`--sphere ${[...s.center, s.radius].map((v) => Number(v.toPrecision(9))).join(',')}`,
    ...state.hair_override.map((h) => `--hair ${shellWord(h)}`), ...state.exclude_override.map((h) => `--exclude ${shellWord(h)}`)].join(' ');
}
function showExport() {
  if (!SHOW_UI) return;
  document.getElementById('export-box').hidden = false;
  // exactly what --params FILE takes (valid against schemas/kirikomi_params.schema.json, as params.json is)
  document.getElementById('export-text').value = JSON.stringify(settings.params, null, 2);
  document.getElementById('export-options').textContent = `kirikomi process ${shellWord(state.source_path || state.source)} -o OUT --params FILE ${exportOptions()}`;
}
function refreshExport() { if (SHOW_UI && !document.getElementById('export-box').hidden) showExport(); }
async function copyParameters() {
  showExport();
  const text = document.getElementById('export-text');
  text.select();
  try {
    await navigator.clipboard.writeText(text.value);
    setStatus('copied the parameters: save them as a file and pass it with --params FILE (the box shows the sphere as --sphere)');
  } catch (error) {
    setStatus('the browser did not let the page copy: the parameters are selected in the box, copy them with Ctrl+C');
  }
}

// ------------------------------------------------------------------------------------------------
/** The canvas size: size= if given, else what fits beside the panel and above the status line. */
function fittingSize() {
  const below = SHOW_UI ? statusLine.offsetHeight + 4 : 0;
  return Math.max(256, Math.min(window.innerHeight - 16 - below, window.innerWidth - (SHOW_UI ? 400 : 16)));
}

/** Parse the address's set= items (as --set): typed by each parameter's kind, each checked by the server's schema
 * on its own so one bad item names itself and the rest still apply. */
async function addressSettings() {
  const sets = {};
  for (const item of query.getAll('set')) {
    const at = item.indexOf('=');
    if (at < 1) { addressProblems.push(`set=${item}: expects name=value`); continue; }
    const key = item.slice(0, at).trim(); const value = item.slice(at + 1).trim();
    const spec = state.parameters.find((p) => p.name === key || p.symbol === key);
    if (!spec) { addressProblems.push(`set=${item}: unknown parameter '${key}'`); continue; }
    // as parameters.parse_set + parse_color: numbers, comma lists; a colour 'r,g,b' is linear, '#rrggbb' sRGB
    let typed = value;
    if (spec.kind === 'number') {
      typed = value === '' ? NaN : Number(value);
      if (!Number.isFinite(typed)) { addressProblems.push(`set=${item}: ${spec.name} takes a number, got '${value}'`); continue; }
    } else if (spec.kind === 'names') typed = value.split(',').map((s) => s.trim()).filter(Boolean);
    else if (spec.kind === 'color' && value !== 'auto' && !value.startsWith('#')) typed = value.split(',').map(Number);
    try {
      await api('/api/check', { params: { [key]: typed } });
      sets[key] = typed;
    } catch (error) { addressProblems.push(`set=${item}: ${error.message.replace(/^check 'params': /, '')}`); }
  }
  if (!Object.keys(sets).length) return;
  try {
    settings.params = (await api('/api/check', { params: sets })).params;
  } catch (error) { addressProblems.push(`set=: ${error.message.replace(/^check 'params': /, '')}`); }
}

async function start() {
  if (!SHOW_UI) document.body.classList.add('canvas-only');
  else document.getElementById('panel').hidden = false;
  state = await api('/api/state');
  settings = { params: clone(state.params), sphere: clone(state.sphere) };
  marksFromState();
  await addressSettings();
  let size = fittingSize();
  if (query.has('size')) {
    const asked = Number(query.get('size'));
    // the reference renderer's limits (RenderOptions)
    if (!Number.isInteger(asked) || asked < 8 || asked > 8192) addressProblems.push(`size=${query.get('size')}: must be an integer in [8, 8192]`);
    else size = asked;
  }
  renderer.setSize(size, size, true);
  camera.aspect = 1;
  await installModel();
  if (query.get('time')) {
    const t = Number(query.get('time'));
    if (Number.isFinite(t)) await setTime(t);
    else addressProblems.push(`time=${query.get('time')}: must be a number of seconds`);
  }
  let placed = false;
  if (query.get('camera')) {
    try { applyCamera(parseCamera(query.get('camera'))); placed = true; } catch (error) { addressProblems.push(`camera=${query.get('camera')}: ${error.message}`); }
  } else if (query.get('view')) {
    try { showView(query.get('view')); placed = true; } catch (error) { addressProblems.push(`view=${query.get('view')}: ${error.message}`); }
  }
  if (!placed) showView('front');
  if (SHOW_UI) {
    document.getElementById('source').innerHTML = `<span class="mono">${esc(state.source)}</span> <span class="note">[${esc(state.format)}] → Save writes ${esc(state.out_dir)}/</span>`;
    buildParamControls();
    buildSphereControls();
    buildParts();
    const views = document.getElementById('views');
    for (const name of Object.keys(namedViews())) {
      const b = document.createElement('button');
      b.textContent = name.replace('_', ' ');
      b.id = `view-${name}`;
      b.addEventListener('click', () => { sweepBox.checked = false; showView(name); });
      views.appendChild(b);
    }
    sweepBox = document.getElementById('sweep');
    document.getElementById('show-sphere').addEventListener('change', requestRender);
    document.getElementById('reset-sphere').addEventListener('click', () => { settings.sphere = clone(state.fitted_sphere); applySettings(); commit(); });
    document.getElementById('undo').addEventListener('click', undo);
    document.getElementById('redo').addEventListener('click', redo);
    document.getElementById('save').addEventListener('click', save);
    document.getElementById('export').addEventListener('click', () => {
      const box = document.getElementById('export-box');
      // once the server is gone the box is the way the work gets out: the button refreshes it, never hides it
      if (box.hidden || serverGone) showExport(); else box.hidden = true;
    });
    document.getElementById('copy-params').addEventListener('click', copyParameters);
    document.getElementById('check').addEventListener('click', runChecks);
    document.getElementById('refit').addEventListener('click', refit);
    document.getElementById('play').addEventListener('click', (e) => { playing = !playing; e.target.textContent = playing ? 'Pause' : 'Play'; });
    document.getElementById('time').addEventListener('input', (e) => setTime(Number(e.target.value)));
    for (const r of document.querySelectorAll('input[name=pick]')) r.addEventListener('change', () => { if (r.checked) pickMode = r.value; });
    window.addEventListener('keydown', (e) => {
      if (!(e.ctrlKey || e.metaKey) || e.altKey || fieldOwnsUndo(e.target)) return; // typing keeps the field's own undo
      if (e.key.toLowerCase() === 'z') { e.preventDefault(); if (e.shiftKey) redo(); else undo(); }
      if (e.key.toLowerCase() === 'y') { e.preventDefault(); redo(); }
    });
    window.addEventListener('beforeunload', (e) => {
      // a reload or a closed tab would lose the tuning: the browser asks first
      if (!unsaved()) return;
      e.preventDefault();
      e.returnValue = '';
    });
  }
  if (!query.has('size') || addressProblems.some((p) => p.startsWith('size='))) {
    // no size asked: the canvas follows the window
    window.addEventListener('resize', () => {
      const next = fittingSize();
      if (next !== renderer.domElement.width) { renderer.setSize(next, next, true); requestRender(); }
    });
  }
  history = [clone(settings)];
  savedSettings = JSON.stringify(settings);
  updateUndoButtons();
  refreshControls();
  draw();
  needsRender = false;
  const messages = [...state.notices];
  if (!state.no_hair) messages.push(`${state.source}: ${hairSummary()}`); // else a notice says what to do
  if (addressProblems.length) {
    // named, and the defaults used instead, so the page is still usable; scripts see the error and never "ready"
    const text = addressProblems.join('; ');
    messages.unshift(`address: ${text} (the page uses the defaults for these)`);
    if (SHOW_UI) document.getElementById('address-error').textContent = `The address asked for what cannot be done: ${text}. The page uses the defaults for these.`;
    setStatus(messages.join('. '));
    document.documentElement.dataset.kirikomiError = text;
    requestAnimationFrame(frame);
    return;
  }
  setStatus(messages.join('. '));
  requestAnimationFrame(() => {
    document.documentElement.dataset.kirikomiReady = '1';
    requestAnimationFrame(frame);
  });
}

start().catch((error) => {
  setStatus(`error: ${error.message}`);
  document.documentElement.dataset.kirikomiError = error.message;
  // nothing below can work without what failed: no control looks usable
  for (const element of document.querySelectorAll('#panel button, #panel input, #panel select')) element.disabled = true;
  console.error(error);
});
