// The page of flatten-service: a mesh in, its pattern and distortion out, through the
// service's own API (options from GET /v1/methods, the work as a job, downloads from the
// job's result). The 3D and pattern views are three.js; everything else is plain DOM.
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { OBJLoader } from 'three/addons/loaders/OBJLoader.js';
import { PLYLoader } from 'three/addons/loaders/PLYLoader.js';
import { STLLoader } from 'three/addons/loaders/STLLoader.js';

const $ = (id) => document.getElementById(id);
const KEY = 'flatten-api-key';
const POLL_MS = 250;
// Above this many faces the views draw a simplified mesh (DRAW_FACES) with smooth colours
// and no edges, and pick a face for the hover only when the pointer rests, so that a
// 1M-face result stays interactive even where WebGL runs on the CPU.
const LARGE_FACES = Number(new URLSearchParams(location.search).get('large_faces')) || 100000;
const DRAW_FACES = Math.min(50000, LARGE_FACES);  // faces drawn of a large result
const EDGE_FACES = 20000;  // edges are drawn up to this many faces (beyond: a grey smear)
const BACKGROUND = 0xe4e7eb;
const DART_COLOUR = 0x00a050;  // darts in the pattern view: green, apart from the RdBu scale
const SEAM_COLOUR = 0x7a1fa2;  // seams on the surface and notches in the pattern: purple
const MOST_LABELS = 400;  // notch labels drawn at most (beyond: the marks alone)

/** The letter of piece ``number`` (1: A, 26: Z, 27: AA), as the core names pieces. */
function pieceLetter(number) {
  let out = '';
  for (let n = number; n > 0; n = Math.floor((n - 1) / 26)) out = String.fromCharCode(65 + ((n - 1) % 26)) + out;
  return out;
}

/** A text label as a sprite ``height`` world units high, drawn over everything. */
function textSprite(text, height, colour = '#3b0f4f') {
  const canvas = document.createElement('canvas');
  const px = 48;
  const ctx = canvas.getContext('2d');
  ctx.font = `bold ${px}px sans-serif`;
  canvas.width = Math.ceil(ctx.measureText(text).width) + 8;
  canvas.height = px + 8;
  ctx.font = `bold ${px}px sans-serif`;
  ctx.fillStyle = colour;
  ctx.textBaseline = 'middle';
  ctx.fillText(text, 4, canvas.height / 2);
  const material = new THREE.SpriteMaterial({ map: new THREE.CanvasTexture(canvas), depthTest: false });
  const sprite = new THREE.Sprite(material);
  sprite.scale.set((height * canvas.width) / canvas.height, height, 1);
  sprite.renderOrder = 3;
  return sprite;
}

const state = {
  methods: null, file: null, job: null, cancelling: false,
  result: null, resultText: null, glb: null, mesh: null, faces: null,
};

// -- the API ------------------------------------------------------------------------------

class Problem extends Error {
  constructor(problem) { super(problem.detail || problem.title); this.problem = problem; }
}

/** fetch() with the API key, turning every error answer (problem+json) into a Problem. */
async function api(path, init = {}) {
  const headers = new Headers(init.headers || {});
  const key = sessionStorage.getItem(KEY);
  if (key) headers.set('X-API-Key', key);
  let answer;
  try {
    answer = await fetch(path, { ...init, headers });
  } catch (err) {
    throw new Problem({ title: 'The service cannot be reached', detail: String(err.message || err),
                        code: 'network_error' });
  }
  if (answer.ok) return answer;
  let problem = {};
  try { problem = await answer.json(); } catch { /* not JSON: described below */ }
  if (!problem.title) {
    problem = { title: `HTTP ${answer.status}`, detail: answer.statusText, status: answer.status };
  }
  if (answer.status === 401) askForKey(problem.detail);
  throw new Problem(problem);
}

function askForKey(reason) {
  $('key-box').hidden = false;
  $('key-reason').textContent = reason || '';
  $('api-key').focus();
}

$('key-box').addEventListener('submit', (event) => {
  event.preventDefault();
  sessionStorage.setItem(KEY, $('api-key').value.trim());
  $('key-box').hidden = true;
  hideError();
  start();
});

function showError(problem) {
  $('error-title').textContent = problem.title || 'Error';
  $('error-detail').textContent = problem.detail || '';
  $('error-code').textContent = problem.code ? `${problem.code} (HTTP ${problem.status ?? '?'})` : '';
  $('error').hidden = false;
}

function hideError() { $('error').hidden = true; }

function fail(err) {
  if (err instanceof Problem) {
    if (err.problem.status !== 401) showError(err.problem);
  } else {
    showError({ title: 'The page failed', detail: String(err.message || err) });
  }
}

// -- options: built from GET /v1/methods, nothing restated here ---------------------------

const plain = (text) => (text || '').replaceAll('`', '');

/** What a JSON Schema property accepts: its named choices and whether it takes a number. */
function kindOf(schema) {
  const choices = [];
  let number = null;
  let boolean = false;
  let nullable = false;
  let list = false;
  for (const branch of schema.anyOf || [schema]) {
    if (branch.enum) choices.push(...branch.enum);
    if ('const' in branch) choices.push(branch.const);
    if (branch.type === 'integer' || branch.type === 'number') number = branch.type;
    if (branch.type === 'boolean') boolean = true;
    if (branch.type === 'null') nullable = true;
    if (branch.type === 'array') list = true;
  }
  return { choices, number, boolean, nullable, list };
}

function rangeText(schema) {
  const parts = [];
  if (schema.minimum !== undefined) parts.push(`>= ${schema.minimum}`);
  if (schema.exclusiveMinimum !== undefined) parts.push(`> ${schema.exclusiveMinimum}`);
  if (schema.maximum !== undefined) parts.push(`<= ${schema.maximum}`);
  return parts.join(', ');
}

function numberInput(name, schema, kind) {
  const input = document.createElement('input');
  input.type = 'number';
  input.id = `opt-${name}`;
  input.step = kind.number === 'integer' ? '1' : 'any';
  if (schema.minimum !== undefined) input.min = schema.minimum;
  if (schema.maximum !== undefined) input.max = schema.maximum;
  return input;
}

function optionField(name, schema) {
  const kind = kindOf(schema);
  const field = document.createElement('div');
  field.className = 'field';
  const label = document.createElement('label');
  label.htmlFor = `opt-${name}`;
  label.textContent = name;
  field.append(label);
  let read;
  if (kind.list) {  // a few numbers (grain): one text field, as the upload form takes it
    const input = document.createElement('input');
    input.type = 'text';
    input.id = `opt-${name}`;
    input.placeholder = 'numbers, comma separated';
    input.value = schema.default == null ? '' : schema.default.join(', ');
    field.append(input);
    read = () => (input.value.trim() === '' ? null : input.value.trim());
  } else if (kind.boolean) {
    const box = document.createElement('input');
    box.type = 'checkbox';
    box.id = `opt-${name}`;
    box.checked = schema.default === true;
    field.append(box);
    read = () => box.checked;
  } else if (kind.choices.length) {
    const select = document.createElement('select');
    select.id = `opt-${name}`;
    if (kind.nullable) select.add(new Option('(none)', ''));  // null: not set
    for (const choice of kind.choices) select.add(new Option(String(choice), String(choice)));
    field.append(select);
    let input = null;
    if (kind.number) {  // a named rule or a number: "a number..." shows the number box
      select.add(new Option(`a number (${rangeText(schema) || kind.number})`, '#'));
      input = numberInput(name, schema, kind);
      input.id = `opt-${name}-number`;
      input.setAttribute('aria-label', `${name}, a number`);
      field.append(input);
    }
    const isNumber = typeof schema.default === 'number';
    select.value = isNumber ? '#' : String(schema.default ?? '');
    if (input) {
      if (isNumber) input.value = schema.default;
      const sync = () => { input.hidden = select.value !== '#'; };
      select.addEventListener('change', sync);
      sync();
    }
    read = () => {
      if (select.value === '#') return input.value === '' ? null : Number(input.value);
      return select.value === '' ? null : select.value;
    };
  } else {
    const input = numberInput(name, schema, kind);
    input.value = schema.default ?? '';
    field.append(input);
    read = () => (input.value === '' ? null : Number(input.value));
  }
  const help = `${name}: ${plain(schema.description)}${rangeText(schema) ? ` (${rangeText(schema)})` : ''}`;
  field.title = help;
  field.addEventListener('focusin', () => { $('option-help').textContent = help; });
  field.addEventListener('mouseenter', () => { $('option-help').textContent = help; });
  return { name, schema, field, read };
}

function buildOptions(methods) {
  const build = (where, parameters) => Object.entries(parameters).map(([name, schema]) => {
    const option = optionField(name, schema);
    $(where).append(option.field);
    return option;
  });
  state.options = [...build('flatten-options', methods.parameters),
                   ...build('export-options', methods.export_parameters)];
  $('opt-colour_by')?.addEventListener('change', () => state.mesh && colour());
  $('opt-units')?.addEventListener('change', () => views.pattern.render());
}

/** The options whose value differs from the API's default, as form fields. */
function changedOptions() {
  const out = {};
  for (const { name, schema, read } of state.options) {
    const value = read();
    if (value !== (schema.default ?? null) && value !== null) out[name] = String(value);
  }
  return out;
}

const optionValue = (name) => state.options?.find((o) => o.name === name)?.read();

// -- the mesh file and its preview --------------------------------------------------------

async function bytesOf(file) {
  let name = file.name.toLowerCase();
  let buffer = await file.arrayBuffer();
  if (name.endsWith('.gz')) {
    const stream = new Blob([buffer]).stream().pipeThrough(new DecompressionStream('gzip'));
    buffer = await new Response(stream).arrayBuffer();
    name = name.slice(0, -3);
  }
  return { buffer, type: name.split('.').pop() };
}

/** OFF as written by CGAL and most tools: counts, vertex lines, face lines (fans). */
function parseOff(text) {
  const lines = text.split('\n').map((l) => l.replace(/#.*/, '').trim()).filter(Boolean);
  let head = lines.shift().split(/\s+/);
  if (/OFF$/.test(head[0])) head = head.length > 1 ? head.slice(1) : lines.shift().split(/\s+/);
  const [nv, nf] = head.map(Number);
  const positions = new Float32Array(3 * nv);
  for (let i = 0; i < nv; i++) positions.set(lines[i].split(/\s+/, 3).map(Number), 3 * i);
  const index = [];
  for (let i = nv; i < nv + nf; i++) {
    const f = lines[i].split(/\s+/).map(Number);
    for (let k = 2; k < f[0]; k++) index.push(f[1], f[k], f[k + 1]);
  }
  const geometry = new THREE.BufferGeometry();
  geometry.setAttribute('position', new THREE.BufferAttribute(positions, 3));
  geometry.setIndex(index);
  return geometry;
}

/** One geometry of every mesh in a loaded object (OBJ groups, glTF scenes). */
function merged(object) {
  object.updateMatrixWorld(true);
  const parts = [];
  object.traverse((o) => { if (o.isMesh) parts.push(o.geometry.clone().applyMatrix4(o.matrixWorld)); });
  const positions = [];
  const index = [];
  for (const g of parts) {
    const base = positions.length / 3;
    const p = g.attributes.position.array;
    const count = g.attributes.position.count;
    for (let i = 0; i < 3 * count; i++) positions.push(p[i]);
    if (g.index) for (const i of g.index.array) index.push(base + i);
    else for (let i = 0; i < count; i++) index.push(base + i);
  }
  const geometry = new THREE.BufferGeometry();
  geometry.setAttribute('position', new THREE.Float32BufferAttribute(positions, 3));
  geometry.setIndex(index);
  return geometry;
}

async function previewGeometry(file) {
  const { buffer, type } = await bytesOf(file);
  const text = () => new TextDecoder().decode(buffer);
  if (type === 'off') return parseOff(text());
  if (type === 'stl') return new STLLoader().parse(buffer);
  if (type === 'ply') return new PLYLoader().parse(buffer);
  if (type === 'obj') return merged(new OBJLoader().parse(text()));
  if (type === 'glb' || type === 'gltf') {
    return merged((await new GLTFLoader().parseAsync(type === 'glb' ? buffer : text(), '')).scene);
  }
  throw new Error(`no preview for .${type}`);
}

async function useFile(file) {
  if (!file) return;
  state.file = file;
  $('file-info').textContent = `${file.name}, ${(file.size / 1024).toFixed(1)} KiB`;
  hideError();
  clearResult();
  $('run').disabled = !state.methods;
  try {
    const geometry = await previewGeometry(file);
    const p3 = geometry.attributes.position.array;
    const index = geometry.index ? geometry.index.array
      : Uint32Array.from({ length: p3.length / 3 }, (_, i) => i);
    const faces = index.length / 3;
    const large = faces > LARGE_FACES;
    if (large) {  // a surface of the same size as its pattern would have
      const area = faceValues(p3, p3, index).area3;
      const shown = decimated(p3, null, index, area, DRAW_FACES);
      views.surface.show(geometryOf(shown.p3, shown.index, true), false, true);
    } else {
      views.surface.show(geometry, false);
    }
    views.pattern.clear();
    $('file-info').textContent += `, ${faces.toLocaleString('en')} faces${large ? ' (drawn simplified)' : ''}`;
  } catch {
    views.surface.clear();
    $('file-info').textContent += ' (no preview in the browser; the service reads it when run)';
  }
}

$('mesh-file').addEventListener('change', (event) => useFile(event.target.files[0]));
$('drop').addEventListener('dragover', (event) => { event.preventDefault(); $('drop').classList.add('over'); });
$('drop').addEventListener('dragleave', () => $('drop').classList.remove('over'));
$('drop').addEventListener('drop', (event) => {
  event.preventDefault();
  $('drop').classList.remove('over');
  useFile(event.dataTransfer.files[0]);
});

async function loadSamples() {
  const { samples } = await (await fetch('/samples')).json();
  for (const sample of samples) {
    const button = document.createElement('button');
    button.type = 'button';
    button.textContent = sample.name;
    button.title = `${sample.source}; ${sample.licence}`;
    button.dataset.testid = `sample-${sample.name}`;
    button.addEventListener('click', async () => {
      const blob = await (await fetch(`/samples/${encodeURIComponent(sample.name)}`)).blob();
      useFile(new File([blob], sample.name));
    });
    $('samples').append(button);
  }
}

// -- the job ------------------------------------------------------------------------------

const sleep = (ms) => new Promise((resolve) => setTimeout(resolve, ms));

/** Fraction (0..1 or null) and stage name of a job's progress, whatever form it takes. */
function progressOf(job) {
  const p = job.progress;
  if (typeof p === 'number') return { fraction: p, stage: job.stage ?? null };
  if (p && typeof p === 'object') {
    return { fraction: p.fraction ?? p.value ?? null, stage: p.stage ?? null };
  }
  return { fraction: null, stage: job.stage ?? null };
}

function showProgress(job) {
  const { fraction, stage } = progressOf(job);
  const bar = $('progress');
  bar.hidden = false;
  if (fraction === null) bar.removeAttribute('value');
  else bar.value = fraction;
  const pct = fraction === null ? '' : ` ${Math.round(100 * fraction)} %`;
  $('status').textContent = `${job.status}${stage ? `: ${stage}` : ''}${pct}`;
}

function setBusy(busy) {
  $('run').disabled = busy || !state.file;
  $('cancel').hidden = !busy;
  $('cancel').disabled = false;
  $('mesh-file').disabled = busy;
  for (const sample of $('samples').querySelectorAll('button')) sample.disabled = busy;
  $('progress').hidden = !busy;
}

async function run() {
  hideError();
  clearResult();
  setBusy(true);
  state.cancelling = false;
  const started = performance.now();
  try {
    const body = new FormData();
    body.append('file', state.file, state.file.name);
    for (const [name, value] of Object.entries(changedOptions())) body.append(name, value);
    let job = await (await api('/v1/jobs/file', { method: 'POST', body })).json();
    state.job = job;
    while (job.status === 'queued' || job.status === 'running') {
      showProgress(job);
      await sleep(POLL_MS);
      job = await (await api(job.status_url)).json();
      state.job = job;
    }
    if (job.status === 'succeeded') {
      $('status').textContent = 'drawing';
      await showResult(job);
      $('status').textContent = `done in ${((performance.now() - started) / 1000).toFixed(1)} s`;
    } else if (job.status === 'failed') {
      showError(job.error);
      $('status').textContent = 'failed';
    } else {
      $('status').textContent = job.status;
    }
  } catch (err) {
    fail(err);
    $('status').textContent = '';
  } finally {
    setBusy(false);
  }
}

$('run').addEventListener('click', run);
$('cancel').addEventListener('click', async () => {
  if (!state.job) return;
  $('cancel').disabled = true;
  $('status').textContent = 'cancelling';
  try { await api(state.job.status_url, { method: 'DELETE' }); } catch (err) { fail(err); }
});

// -- the result ---------------------------------------------------------------------------

/** Per-face A'/A, strain of the most strained edge, flips and areas, from the GLB's
 *  surface (p3) and pattern (p2) positions and its triangles (index). */
function faceValues(p3, p2, index) {
  const m = index.length / 3;
  const areaRatio = new Float64Array(m);
  const edgeStrain = new Float64Array(m);
  const flipped = new Uint8Array(m);
  let area3 = 0;
  let area2 = 0;
  const len = (p, a, b) => Math.hypot(p[3 * a] - p[3 * b], p[3 * a + 1] - p[3 * b + 1],
                                       p[3 * a + 2] - p[3 * b + 2]);
  for (let f = 0; f < m; f++) {
    const a = index[3 * f], b = index[3 * f + 1], c = index[3 * f + 2];
    const ux = p3[3 * b] - p3[3 * a], uy = p3[3 * b + 1] - p3[3 * a + 1], uz = p3[3 * b + 2] - p3[3 * a + 2];
    const vx = p3[3 * c] - p3[3 * a], vy = p3[3 * c + 1] - p3[3 * a + 1], vz = p3[3 * c + 2] - p3[3 * a + 2];
    const a3 = 0.5 * Math.hypot(uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx);
    const signed = 0.5 * ((p2[3 * b] - p2[3 * a]) * (p2[3 * c + 1] - p2[3 * a + 1])
                        - (p2[3 * b + 1] - p2[3 * a + 1]) * (p2[3 * c] - p2[3 * a]));
    area3 += a3;
    area2 += Math.abs(signed);
    areaRatio[f] = Math.abs(signed) / a3;
    flipped[f] = signed <= 0;
    let worst = 0;
    for (const [i, j] of [[a, b], [b, c], [c, a]]) {
      const l3 = len(p3, i, j);
      const s = (len(p2, i, j) - l3) / l3;
      if (Math.abs(s) > Math.abs(worst)) worst = s;
    }
    edgeStrain[f] = worst;
  }
  return { area_ratio: areaRatio, edge_strain: edgeStrain, flipped, area3, area2, count: m };
}

// RdBu reversed (ColorBrewer, as the PNG picture): blue shrunk, white exact, red stretched.
const STOPS = ['#053061', '#2166ac', '#4393c3', '#92c5de', '#d1e5f0', '#f7f7f7',
               '#fddbc7', '#f4a582', '#d6604d', '#b2182b', '#67001f'].map((h) => new THREE.Color(h));
const LUT = Array.from({ length: 256 }, (_, i) => {
  const t = (i / 255) * (STOPS.length - 1);
  const k = Math.min(Math.floor(t), STOPS.length - 2);
  return STOPS[k].clone().lerp(STOPS[k + 1], t - k);  // linear RGB (three's working space)
});

/** Where each value falls on the colour bar, [0, 1], and the bar's ends and label, as the
 *  picture does it: the central 99 % of the values, at least +-1 % (log scale for A'/A). */
function colourScale(values, by) {
  const logs = by === 'area_ratio';
  const sorted = Float64Array.from(values, (v) => (logs ? Math.log(Math.max(v, 1e-300)) : v)).sort();
  const q = (p) => sorted[Math.min(sorted.length - 1, Math.round(p * (sorted.length - 1)))];
  const reach = Math.max(Math.abs(q(0.005)), Math.abs(q(0.995)), logs ? Math.log(1.01) : 0.01);
  const position = logs ? (v) => 0.5 + Math.log(Math.max(v, 1e-300)) / (2 * reach)
                        : (v) => 0.5 + v / (2 * reach);
  const ticks = logs ? [Math.exp(-reach), 1, Math.exp(reach)] : [-reach, 0, reach];
  const label = logs ? "A'/A per face (log scale, 1 = exact)"
                     : "strain (L' - L) / L of each face's most strained edge (0 = exact)";
  return { position, ticks, label };
}

function drawColourBar(scale) {
  const bar = $('colour-bar');
  const g = bar.getContext('2d');
  for (let i = 0; i < bar.width; i++) {
    g.fillStyle = `#${LUT[Math.round((255 * i) / (bar.width - 1))].getHexString(THREE.SRGBColorSpace)}`;
    g.fillRect(i, 0, 1, bar.height);
  }
  const spans = $('colour-ticks').children;
  scale.ticks.forEach((t, i) => { spans[i].textContent = Number(t.toPrecision(3)).toString(); });
  $('colour-label').textContent = scale.label;
  $('legend').classList.add('shown');
}

/** Colour both views by the chosen quantity (the colour_by option). */
function colour() {
  const by = optionValue('colour_by') === 'edge_strain' ? 'edge_strain' : 'area_ratio';
  const values = state.faces[by];
  const scale = colourScale(values, by);
  const m = state.faces.count;
  const faceColour = (f) => (state.faces.flipped[f] ? new THREE.Color(0, 0, 0)
    : LUT[Math.round(255 * Math.min(1, Math.max(0, scale.position(values[f]))))]);
  let colours;
  if (state.mesh.large) {  // per drawn vertex: the mean colour position of its faces
    const { index, shown } = state.mesh;
    const k = shown.count.length;
    const sum = new Float64Array(k);
    const weight = new Float64Array(k);
    for (let f = 0; f < m; f++) {
      const t = Math.min(1, Math.max(0, scale.position(values[f])));
      for (let c = 0; c < 3; c++) {
        const id = shown.cluster[index[3 * f + c]];
        sum[id] += t;
        weight[id] += 1;
      }
    }
    colours = new Float32Array(3 * k);
    for (let i = 0; i < k; i++) LUT[Math.round(255 * (weight[i] ? sum[i] / weight[i] : 0.5))].toArray(colours, 3 * i);
  } else {  // per face: each triangle has its own three vertices
    colours = new Float32Array(9 * m);
    for (let f = 0; f < m; f++) {
      const c = faceColour(f);
      for (let k = 0; k < 3; k++) c.toArray(colours, 9 * f + 3 * k);
    }
  }
  for (const view of [views.surface, views.pattern]) {
    view.mesh.geometry.setAttribute('color', new THREE.BufferAttribute(colours, 3));
    view.render();
  }
  drawColourBar(scale);
}

function geometryOf(positions, index, large) {
  const geometry = new THREE.BufferGeometry();
  geometry.setAttribute('position', new THREE.BufferAttribute(positions, 3));
  geometry.setIndex(new THREE.BufferAttribute(index, 1));
  if (large) return geometry;
  return geometry.toNonIndexed();  // face k is vertices 3k..3k+2: flat per-face colours
}

const LABELS = {
  area_error: 'E_S, area error', shape_error: 'E_C, shape error',
  shape_error_unique_edges: 'E_C, each edge once', flipped_faces: 'flipped faces',
  area_ratio_min: "A'/A, least", area_ratio_max: "A'/A, most",
  strain_max: '|strain|, most', strain_p95: '|strain|, 95th percentile',
  max_strain: 'strain limit', limit_met: 'strain limit met',
};

const shown = (v) => (Number.isInteger(v) ? String(v) : Number(v).toPrecision(4));
/** A metric's text: yes/no for a flag (limit_met), else the number. */
const metricText = (v) => (typeof v === 'boolean' ? (v ? 'yes' : 'no') : shown(v));

function metricsTable(result, faces) {
  const body = $('metrics').tBodies[0];
  body.replaceChildren();
  const row = (label, text, testid, value) => {
    const tr = body.insertRow();
    tr.insertCell().textContent = label;
    const td = tr.insertCell();
    td.textContent = text;
    if (testid) { td.dataset.testid = testid; td.dataset.value = String(value); }
  };
  for (const [name, value] of Object.entries(result.metrics)) {
    if (value === null) continue;  // max_strain and limit_met without a strain limit
    row(LABELS[name] || name, metricText(value), `metric-${name}`, value);
  }
  if (result.darts) {
    const d = result.darts;
    row('darts', `${d.count} (${d.stop}), ${(100 * d.length_ratio).toFixed(1)} % of the boundary's length`,
        'metric-darts', d.count);
    if (d.pieces > 1) {
      row('pieces', `${d.pieces}, seams ${(100 * d.seam_length / d.boundary_length).toFixed(1)} % of the boundary's length`,
          'metric-pieces', d.pieces);
    }
    if (d.joins.length || d.items.length) {
      const tol = d.seam_tolerance === null ? 'not matched' : `tolerance ${(100 * d.seam_tolerance).toFixed(2)} %`;
      row('seam mismatch', `${(100 * d.mismatch_max).toFixed(2)} % at most (${tol}), ${d.notches.length} notches`,
          'metric-seam_mismatch', d.mismatch_max);
    }
  }
  const unit = unitName();
  row('3D area', `${shown(faces.area3)} ${unit}²`, 'metric-area_3d', faces.area3);
  row('pattern area', `${shown(faces.area2)} ${unit}² (${((100 * (faces.area2 - faces.area3)) / faces.area3).toFixed(2)} %)`,
      'metric-area_pattern', faces.area2);
  const total = result.timings_ms?.total;
  if (total !== undefined) row('time', `${(total / 1000).toFixed(3)} s`, 'metric-time_ms', total);
  row('faces, vertices', `${faces.count}, ${result.uv.length}`);
}

async function showResult(job) {
  // The GLB first (the views need only it), then the JSON (metrics, the JSON download).
  const glbAnswer = api(`${job.result_url}?format=glb`);
  const jsonAnswer = api(job.result_url, { headers: { Accept: 'application/json' } });
  jsonAnswer.catch(() => {});  // awaited below; not an unhandled rejection meanwhile
  state.glb = await (await glbAnswer).arrayBuffer();
  const gltf = await new GLTFLoader().parseAsync(state.glb, '');
  const surface = await gltf.parser.getDependency('mesh', 0);  // the 3D surface
  const pattern = await gltf.parser.getDependency('mesh', 1);  // the planar (u, v, 0) sheet
  const p3 = surface.geometry.attributes.position.array;
  const p2 = pattern.geometry.attributes.position.array;
  const index = surface.geometry.index.array;
  const large = index.length / 3 > LARGE_FACES;
  state.faces = faceValues(p3, p2, index);
  const shown = large ? decimated(p3, p2, index, state.faces.area2, DRAW_FACES)
    : { p3, p2, index, face: null, cluster: null, count: null };
  state.mesh = { p3, p2, index, n: p3.length / 3, large, shown };
  views.surface.show(geometryOf(shown.p3, shown.index, large), true, large);
  views.pattern.show(geometryOf(shown.p2, shown.index, large), true, large);
  colour();
  const note = $('view-note');
  note.hidden = !large;
  note.textContent = large ? `Large mesh (${state.faces.count.toLocaleString('en')} faces): `
    + `drawn simplified to ${(shown.index.length / 3).toLocaleString('en')} faces with colours `
    + 'smoothed per vertex and no edges; the metrics, the hover values and the downloads are '
    + 'those of the full mesh.' : '';
  $('status').textContent = 'reading the metrics';
  state.resultText = await (await jsonAnswer).text();
  state.result = JSON.parse(state.resultText);
  metricsTable(state.result, state.faces);
  views.pattern.showDarts(state.result.darts);
  views.pattern.showSeams(state.result, state.mesh);
  views.surface.showSeams(state.result, state.mesh);
  $('results').hidden = false;
}

/** A display mesh of about ``target`` faces of a large one, by vertex clustering on a grid
 *  of square cells (cubes for ``p2`` null): the vertices in a cell merge into one at their
 *  mean, and the faces left with three distinct corners are kept, each remembering a face
 *  of the full mesh (for the hover). The cells tile the pattern when there is one: close
 *  in the pattern is close on the surface, so one clustering serves both views. */
function decimated(p3, p2, index, area, target) {
  const base = p2 || p3;
  const dims = p2 ? 2 : 3;
  const n = p3.length / 3;
  const cell = Math.sqrt(area / (target / 2)) || 1;  // a disk has about two faces per vertex
  const lo = [Infinity, Infinity, Infinity];
  const hi = [-Infinity, -Infinity, -Infinity];
  for (let i = 0; i < n; i++) {
    for (let d = 0; d < dims; d++) {
      lo[d] = Math.min(lo[d], base[3 * i + d]);
      hi[d] = Math.max(hi[d], base[3 * i + d]);
    }
  }
  const nx = Math.floor((hi[0] - lo[0]) / cell) + 1;
  const ny = Math.floor((hi[1] - lo[1]) / cell) + 1;
  const cluster = new Int32Array(n);
  const ids = new Map();
  for (let i = 0; i < n; i++) {
    const at = (d) => Math.floor((base[3 * i + d] - lo[d]) / cell);
    const key = at(0) + nx * (at(1) + (dims === 3 ? ny * at(2) : 0));
    let id = ids.get(key);
    if (id === undefined) { id = ids.size; ids.set(key, id); }
    cluster[i] = id;
  }
  const k = ids.size;
  const count = new Float64Array(k);
  for (let i = 0; i < n; i++) count[cluster[i]] += 1;
  const mean = (p) => {
    if (!p) return null;
    const sum = new Float64Array(3 * k);
    for (let i = 0; i < n; i++) for (let d = 0; d < 3; d++) sum[3 * cluster[i] + d] += p[3 * i + d];
    return Float32Array.from(sum, (v, j) => v / count[Math.floor(j / 3)]);
  };
  const kept = [];
  const face = [];
  for (let f = 0; f < index.length / 3; f++) {
    const a = cluster[index[3 * f]], b = cluster[index[3 * f + 1]], c = cluster[index[3 * f + 2]];
    if (a !== b && b !== c && a !== c) { kept.push(a, b, c); face.push(f); }
  }
  return { p3: mean(p3), p2: mean(p2), index: Uint32Array.from(kept), face: Uint32Array.from(face),
           cluster, count };
}

function clearResult() {
  state.result = state.resultText = state.glb = state.mesh = state.faces = null;
  $('results').hidden = true;
  $('view-note').hidden = true;
  $('legend').classList.remove('shown');
  $('hover').textContent = "Point at a face to read its A'/A and strain.";
  views.pattern.clear();
}

function baseName(name) {
  const bare = name.replace(/\.gz$/i, '');
  return bare.includes('.') ? bare.slice(0, bare.lastIndexOf('.')) : bare;
}

async function download(format) {
  try {
    let blob;
    if (format === 'json') blob = new Blob([state.resultText], { type: 'application/json' });
    else if (format === 'glb') blob = new Blob([state.glb], { type: 'model/gltf-binary' });
    else blob = await (await api(`${state.job.result_url}?format=${format}`)).blob();
    const link = document.createElement('a');
    link.href = URL.createObjectURL(blob);
    link.download = `${baseName(state.file.name)}.${format}`;
    document.body.append(link);
    link.click();
    link.remove();
    setTimeout(() => URL.revokeObjectURL(link.href), 60000);
  } catch (err) {
    fail(err);
  }
}

for (const button of $('downloads').querySelectorAll('button')) {
  button.addEventListener('click', () => download(button.dataset.format));
}

// -- the views ----------------------------------------------------------------------------

const unitName = () => {
  const units = optionValue('units');
  return !units || units === 'unitless' ? 'units' : units;
};

/** A three.js view that renders on demand (after a change), never in a loop. */
class View {
  constructor(element, planar) {
    this.element = element;
    this.planar = planar;
    this.canvas = element.querySelector('canvas');
    this.renderer = new THREE.WebGLRenderer({ canvas: this.canvas, antialias: true });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio, 2));
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(BACKGROUND);
    if (planar) {
      this.camera = new THREE.OrthographicCamera(-1, 1, 1, -1, -10, 10);
      this.controls = new OrbitControls(this.camera, this.canvas);
      this.controls.enableRotate = false;
      this.controls.screenSpacePanning = true;
      this.controls.mouseButtons = { LEFT: THREE.MOUSE.PAN, MIDDLE: THREE.MOUSE.DOLLY, RIGHT: THREE.MOUSE.PAN };
    } else {
      this.camera = new THREE.PerspectiveCamera(35, 1, 0.01, 100);
      this.controls = new OrbitControls(this.camera, this.canvas);
      this.scene.add(new THREE.HemisphereLight(0xffffff, 0x8090a0, 2.2));
      const light = new THREE.DirectionalLight(0xffffff, 1.4);
      light.position.set(0.5, 1, 1);
      this.camera.add(light);
      this.scene.add(this.camera);
    }
    this.controls.addEventListener('change', () => this.render());
    this.marker = new THREE.LineLoop(new THREE.BufferGeometry(),
      new THREE.LineBasicMaterial({ color: 0x000000, depthTest: false }));
    this.marker.renderOrder = 2;
    this.marker.visible = false;
    this.scene.add(this.marker);
    new ResizeObserver(() => this.resize()).observe(element);
    this.canvas.addEventListener('pointermove', (event) => hover(this, event));
    this.canvas.addEventListener('pointerleave', () => hover(this, null));
  }

  resize() {
    const { clientWidth: w, clientHeight: h } = this.element;
    if (!w || !h) return;
    this.renderer.setSize(w, h, false);
    this.fitAspect();
    this.render();
  }

  fitAspect() {
    const { clientWidth: w, clientHeight: h } = this.element;
    if (this.planar) {
      const half = this.halfHeight || 1;
      this.camera.top = half;
      this.camera.bottom = -half;
      this.camera.left = (-half * w) / h;
      this.camera.right = (half * w) / h;
    } else {
      this.camera.aspect = w / h;
    }
    this.camera.updateProjectionMatrix();
  }

  clear() {
    for (const o of [this.mesh, this.edges, this.darts]) {
      if (o) { this.scene.remove(o); o.geometry.dispose(); }
    }
    this.mesh = this.edges = this.darts = null;
    this.element.dataset.darts = 0;
    this.clearSeams();
    this.marker.visible = false;
    if (this.planar) $('scale-bar').hidden = true;
    this.render();
  }

  /** Show a geometry; ``coloured``: with vertex colours (set later by colour());
   *  ``large``: a simplified large mesh (smooth shading, no edges). */
  show(geometry, coloured, large = false) {
    this.clear();
    if (!this.planar) geometry.computeVertexNormals();
    const material = this.planar
      ? new THREE.MeshBasicMaterial({ vertexColors: !!coloured, color: coloured ? 0xffffff : 0xb8c4d0, side: THREE.DoubleSide })
      : new THREE.MeshLambertMaterial({ vertexColors: !!coloured, color: coloured ? 0xffffff : 0xb8c4d0,
                                        side: THREE.DoubleSide, flatShading: !large });
    this.mesh = new THREE.Mesh(geometry, material);
    this.scene.add(this.mesh);
    if (!large && geometry.attributes.position.count <= 3 * EDGE_FACES) {
      const faces = geometry.attributes.position.count / 3;  // fainter as they crowd
      const opacity = Math.min(0.3, Math.max(0.06, 0.3 * Math.sqrt(500 / faces)));
      this.edges = new THREE.LineSegments(new THREE.WireframeGeometry(geometry),
        new THREE.LineBasicMaterial({ color: 0x000000, transparent: true, opacity }));
      this.scene.add(this.edges);
    }
    this.fit(geometry);
  }

  /** Draw the darts of the answer (each one's two sides, boundary to tip) over the
   *  pattern: the GLB's planar mesh is already cut along them, this marks where. */
  showDarts(darts) {
    if (this.darts) { this.scene.remove(this.darts); this.darts.geometry.dispose(); }
    this.darts = null;
    this.element.dataset.darts = darts ? darts.count : 0;
    if (!darts || !darts.items.length) { this.render(); return; }
    const points = [];
    for (const { sides } of darts.items) {
      for (const side of sides) {
        for (let k = 0; k + 1 < side.length; k++) points.push(...side[k], 0.01, ...side[k + 1], 0.01);
      }
    }
    this.darts = new THREE.LineSegments(
      new THREE.BufferGeometry().setAttribute('position', new THREE.Float32BufferAttribute(points, 3)),
      new THREE.LineBasicMaterial({ color: DART_COLOUR, depthTest: false }));
    this.darts.renderOrder = 1;
    this.scene.add(this.darts);
    this.render();
  }

  clearSeams() {
    if (this.seams) {
      this.scene.remove(this.seams);
      this.seams.traverse((o) => { o.geometry?.dispose(); o.material?.map?.dispose(); });
    }
    this.seams = null;
    this.labelTriangles = 0;
    this.element.dataset.notches = 0;
    this.element.dataset.pieces = '';
  }

  /** Label the pieces (A, B, ...) and, in the pattern, draw the notches with their
   *  labels (A3 meets B3); on the surface, draw the seams between the pieces. */
  showSeams(result, mesh) {
    this.clearSeams();
    const darts = result.darts;
    const patches = result.patches;
    if (!darts || (darts.pieces <= 1 && !darts.notches.length)) { this.render(); return; }
    const group = new THREE.Group();
    const planarFaces = result.planar_mesh.faces;
    const base = result.planar_mesh.index_base;
    const positions = this.planar ? mesh.p2 : mesh.p3;
    const box = new THREE.Box3().setFromBufferAttribute(new THREE.Float32BufferAttribute(positions, 3));
    const extent = box.getSize(new THREE.Vector3()).length();
    const z = this.planar ? 0.02 : 0;
    // each piece's letter at its vertex nearest the mean of its vertices
    const pieces = patches ? patches.map((p) => [p.patch, p.faces]) : [[1, null]];
    const letters = [];
    for (const [number, rows] of pieces) {
      const ids = new Set();
      const faceRows = rows || planarFaces.map((_, k) => k);
      for (const r of faceRows) for (const v of planarFaces[r]) ids.add(v - base);
      const mean = new THREE.Vector3();
      for (const v of ids) mean.add(new THREE.Vector3().fromArray(positions, 3 * v));
      mean.divideScalar(Math.max(ids.size, 1));
      let best = null;
      let bestDistance = Infinity;
      for (const v of ids) {
        const p = new THREE.Vector3().fromArray(positions, 3 * v);
        const d = p.distanceToSquared(mean);
        if (d < bestDistance) { bestDistance = d; best = p; }
      }
      if (!best) continue;
      const label = textSprite(pieceLetter(number), 0.06 * extent);
      label.position.set(best.x, best.y, best.z + z);
      group.add(label);
      letters.push(pieceLetter(number));
    }
    const points = [];
    if (this.planar) {  // the notches: a short mark into the piece, and its label
      const mark = 0.012 * extent;
      darts.notches.forEach((n, k) => {
        const [u, v] = n.point;
        const [du, dv] = n.direction;
        points.push(u, v, z, u + mark * du, v + mark * dv, z);
        if (k < MOST_LABELS) {
          const label = textSprite(n.label, 1.6 * mark, '#006060');
          label.position.set(u + 2.6 * mark * du, v + 2.6 * mark * dv, z);
          group.add(label);
        }
      });
      this.element.dataset.notches = darts.notches.length;
    } else {  // the seams on the surface, along their vertices (planar ids: a point a smooth seam added is a vertex of its own)
      for (const join of darts.joins) {
        const ids = join.vertices;
        for (let k = 0; k + 1 < ids.length; k++) {
          const a = 3 * (ids[k] - base);
          const b = 3 * (ids[k + 1] - base);
          points.push(positions[a], positions[a + 1], positions[a + 2],
                      positions[b], positions[b + 1], positions[b + 2]);
        }
      }
    }
    if (points.length) {
      group.add(new THREE.LineSegments(
        new THREE.BufferGeometry().setAttribute('position', new THREE.Float32BufferAttribute(points, 3)),
        new THREE.LineBasicMaterial({ color: this.planar ? 0x00a0a0 : SEAM_COLOUR, depthTest: false })));
    }
    group.renderOrder = 3;
    this.seams = group;
    this.labelTriangles = 2 * group.children.filter((o) => o.isSprite).length;
    this.element.dataset.pieces = letters.join(' ');
    this.scene.add(group);
    this.render();
  }

  fit(geometry) {
    geometry.computeBoundingSphere();
    geometry.computeBoundingBox();
    const { center, radius } = geometry.boundingSphere;
    if (this.planar) {
      const box = geometry.boundingBox;
      const { clientWidth: w, clientHeight: h } = this.element;
      const sx = box.max.x - box.min.x;
      const sy = box.max.y - box.min.y;
      this.halfHeight = 0.55 * Math.max(sy, (sx * h) / Math.max(w, 1)) || 1;
      this.camera.position.set(center.x, center.y, 5);
      this.camera.zoom = 1;
      this.controls.target.set(center.x, center.y, 0);
    } else {
      const distance = radius / Math.sin((this.camera.fov * Math.PI) / 360) * 1.15;
      this.camera.near = distance / 100;
      this.camera.far = distance * 100;
      this.camera.position.copy(center).add(new THREE.Vector3(0.35, -0.6, 0.72).multiplyScalar(distance));
      this.controls.target.copy(center);
    }
    this.fitAspect();
    this.controls.update();
    this.render();
  }

  render() {
    if (this.pending) return;
    this.pending = requestAnimationFrame(() => {
      this.pending = 0;
      this.renderer.render(this.scene, this.camera);
      if (this.planar) scaleBar(this);
      // Faces drawn by the last frame: a hook for tests and the screenshot script.
      // (the labels' sprites, two triangles each, are not faces)
      this.element.dataset.drawn = this.mesh
        ? this.renderer.info.render.triangles - (this.labelTriangles || 0) : 0;
    });
  }
}

/** A round length (1, 2 or 5 times a power of ten) about 120 px long, in the units. */
function scaleBar(view) {
  const bar = $('scale-bar');
  if (!view.mesh) { bar.hidden = true; return; }
  const perPixel = (view.camera.right - view.camera.left) / view.camera.zoom / view.element.clientWidth;
  const want = 120 * perPixel;
  const power = 10 ** Math.floor(Math.log10(want));
  const length = [5, 2, 1].map((k) => k * power).find((l) => l <= want) || power;
  bar.hidden = false;
  bar.firstElementChild.style.width = `${length / perPixel}px`;
  const value = Number(length.toPrecision(3));
  const unit = unitName();
  bar.lastElementChild.textContent = `${value} ${unit === 'units' && value === 1 ? 'unit' : unit}`;
}

const views = { surface: new View($('view-3d'), false), pattern: new View($('view-pattern'), true) };

// -- hover: the face under the pointer, its values, outlined in both views ---------------

const raycaster = new THREE.Raycaster();
let hoverTimer = 0;
let hoverFrame = 0;

function hover(view, event) {
  clearTimeout(hoverTimer);
  if (!event || !state.faces || !view.mesh) return;
  const pick = () => { hoverFrame = 0; pickFace(view, event); };
  if (state.mesh.large) hoverTimer = setTimeout(pick, 150);  // rests: one pick of 1M faces
  else if (!hoverFrame) hoverFrame = requestAnimationFrame(pick);
}

function pickFace(view, event) {
  const rect = view.canvas.getBoundingClientRect();
  const ndc = new THREE.Vector2(((event.clientX - rect.left) / rect.width) * 2 - 1,
                                -((event.clientY - rect.top) / rect.height) * 2 + 1);
  raycaster.setFromCamera(ndc, view.camera);
  const hit = raycaster.intersectObject(view.mesh, false)[0];
  for (const v of [views.surface, views.pattern]) v.marker.visible = false;
  if (!hit) {
    $('hover').textContent = "Point at a face to read its A'/A and strain.";
  } else {
    const { p3, p2, index, shown } = state.mesh;
    const f = shown.face ? shown.face[hit.faceIndex] : hit.faceIndex;  // of the full mesh
    for (const [v, p] of [[views.surface, p3], [views.pattern, p2]]) {
      const corners = [0, 1, 2].flatMap((k) => Array.from(p.subarray(3 * index[3 * f + k], 3 * index[3 * f + k] + 3)));
      v.marker.geometry.setAttribute('position', new THREE.Float32BufferAttribute(corners, 3));
      v.marker.visible = true;
    }
    const strain = state.faces.edge_strain[f];
    $('hover').textContent = `face ${f}: A'/A ${state.faces.area_ratio[f].toPrecision(4)}, `
      + `strain ${strain >= 0 ? '+' : ''}${strain.toPrecision(3)} (its most strained edge)`
      + (state.faces.flipped[f] ? ', flipped' : '');
  }
  for (const v of [views.surface, views.pattern]) v.render();
}

// -- start --------------------------------------------------------------------------------

async function start() {
  try {
    if (!state.methods) {
      const methods = await (await api('/v1/methods')).json();
      state.methods = methods;
      buildOptions(methods);
    }
    $('run').disabled = !state.file;
  } catch (err) {
    fail(err);
  }
}

loadSamples().catch(fail);
start();
