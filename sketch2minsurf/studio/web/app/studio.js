// The studio's page: a skeleton editor in three.js over the studio's JSON API.
// Coordinates are the camera frame of docs/frames.md (x right, y up, z towards the viewer), so
// the 3-D view's default camera looks at the skeleton as the sketch shows it.
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { TransformControls } from 'three/addons/controls/TransformControls.js';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';

const $ = (id) => document.getElementById(id);
const OPERATOR_COLOURS = { link: 0x2d6cdf, merge: 0x17a05d, offlink: 0xe07b00 };
const SOLID_COLOUR = 0x333333;
const HISTORY_LIMIT = 200;

// Everything a test or the benchmark reads back (window.studio).
const studio = {
  skeleton: { nodes: [], edges: [] },
  selected: null,            // {kind: 'node' | 'edge', index}
  decodes: 0,                // decodes whose surface is shown
  ready: false,              // page interactive: 3-D view drawn, examples listed
  timings: {},               // {interactive, decode: ms request to surface shown, predict: ms}
  lastFiles: null,
  lastReport: null,
  model: null,
  shown: { surface: 0, shell: 0 },  // triangles of the meshes in the 3-D view
};
window.studio = studio;

let undoStack = [], redoStack = [];
let connecting = false;

// ---------- status line ----------
function say(text, isError = false) {
  const s = $('status');
  s.textContent = text;
  s.className = isError ? 'error' : '';
}

async function api(path, options = {}) {
  const res = await fetch(path, options);
  let body = null;
  try { body = await res.json(); } catch (e) { body = { error: `${res.status} ${res.statusText}` }; }
  if (!res.ok) throw new Error(body.error || `${res.status} ${res.statusText}`);
  return body;
}

// ---------- skeleton state, undo and redo ----------
function snapshot() { return JSON.stringify(studio.skeleton); }

function pushHistory() {
  undoStack.push(snapshot());
  if (undoStack.length > HISTORY_LIMIT) undoStack.shift();
  redoStack = [];
  updateButtons();
}

function setSkeleton(sk, { record = true, keepSelection = false } = {}) {
  if (record) pushHistory();
  studio.skeleton = normalise(sk);
  if (!keepSelection) studio.selected = null;
  else if (studio.selected) {
    const n = studio.selected.kind === 'node' ? studio.skeleton.nodes.length : studio.skeleton.edges.length;
    if (studio.selected.index >= n) studio.selected = null;
  }
  changed();
}

function normalise(sk) {
  return {
    nodes: (sk.nodes || []).map((n) => ({ x: +n.x, y: +n.y, z: +n.z, size: n.size == null ? null : +n.size })),
    edges: (sk.edges || []).map((e) => {
      const out = { source: e.source | 0, target: e.target | 0, type: e.type === 'virtual' ? 'virtual' : 'solid' };
      if (out.type === 'virtual') out.operator = e.operator || 'link';
      return out;
    }),
  };
}

// A skeleton from elsewhere (an example, a file, the model): the old surface is not its surface.
function newSkeleton(sk, example = '') {
  setSkeleton(sk);
  $('example').value = example;
  surfaceGroup.clear();
  shellGroup.clear();
  studio.shown = { surface: 0, shell: 0 };
  $('report').replaceChildren();
  $('downloads').replaceChildren();
  studio.lastFiles = null;
  $('stale').hidden = true;
  frameSkeleton();
}

function undo() {
  if (!undoStack.length) return;
  redoStack.push(snapshot());
  studio.skeleton = JSON.parse(undoStack.pop());
  studio.selected = null;
  changed();
}

function redo() {
  if (!redoStack.length) return;
  undoStack.push(snapshot());
  studio.skeleton = JSON.parse(redoStack.pop());
  studio.selected = null;
  changed();
}

function changed() {
  drawSkeleton3d();
  drawOverlay();
  fillSelects();
  fillInspector();
  updateButtons();
  if (studio.lastFiles) $('stale').hidden = false;
}

function updateButtons() {
  $('undo').disabled = !undoStack.length;
  $('redo').disabled = !redoStack.length;
  $('delete').disabled = !studio.selected;
  $('add-edge').disabled = !(studio.selected && studio.selected.kind === 'node');
  $('decode').disabled = !studio.skeleton.nodes.length;
  const sk = studio.skeleton;
  $('counts').textContent = `${sk.nodes.length} nodes, ${sk.edges.length} edges`;
}

// ---------- editing ----------
function select(kind, index) {
  studio.selected = index == null || index < 0 ? null : { kind, index };
  if (connecting && kind === 'node' && connecting.from !== index && index != null) {
    addEdge(connecting.from, index);
  }
  connecting = false;
  $('add-edge').classList.remove('active');
  drawSkeleton3d();
  drawOverlay();
  fillSelects();
  fillInspector();
  updateButtons();
}

function addNode() {
  const sk = studio.skeleton;
  const sel = studio.selected && studio.selected.kind === 'node' ? studio.selected.index : null;
  const base = sel != null ? sk.nodes[sel] : { x: 0, y: 0, z: 0, size: 0.1 };
  const size = base.size || 0.1;
  const next = structuredClone(sk);
  next.nodes.push({ x: base.x + 6 * size, y: base.y, z: base.z, size });
  if (sel != null) next.edges.push({ source: sel, target: next.nodes.length - 1, type: 'solid' });
  setSkeleton(next);
  select('node', next.nodes.length - 1);
}

function addEdge(a, b) {
  const sk = studio.skeleton;
  if (sk.edges.some((e) => (e.source === a && e.target === b) || (e.source === b && e.target === a))) {
    say(`nodes ${a} and ${b} are already joined`, true);
    return;
  }
  const next = structuredClone(sk);
  next.edges.push({ source: a, target: b, type: 'solid' });
  setSkeleton(next);
  studio.selected = { kind: 'edge', index: next.edges.length - 1 };
  say(`edge ${next.edges.length - 1}: nodes ${a}-${b}`);
}

function deleteSelected() {
  const sel = studio.selected;
  if (!sel) return;
  const next = structuredClone(studio.skeleton);
  if (sel.kind === 'edge') {
    next.edges.splice(sel.index, 1);
  } else {
    const i = sel.index;
    next.nodes.splice(i, 1);
    next.edges = next.edges
      .filter((e) => e.source !== i && e.target !== i)
      .map((e) => ({ ...e, source: e.source > i ? e.source - 1 : e.source, target: e.target > i ? e.target - 1 : e.target }));
  }
  setSkeleton(next);
}

function editNode(field, value) {
  const sel = studio.selected;
  if (!sel || sel.kind !== 'node' || !Number.isFinite(value)) return;
  const next = structuredClone(studio.skeleton);
  next.nodes[sel.index][field] = value;
  setSkeleton(next, { keepSelection: true });
}

function editEdge(field, value) {
  const sel = studio.selected;
  if (!sel || sel.kind !== 'edge') return;
  const next = structuredClone(studio.skeleton);
  const e = next.edges[sel.index];
  e[field] = value;
  if (e.type === 'solid') delete e.operator;
  else if (!e.operator) e.operator = 'link';
  setSkeleton(next, { keepSelection: true });
}

function fillSelects() {
  const sk = studio.skeleton, sel = studio.selected;
  const ns = $('node-select'), es = $('edge-select');
  ns.replaceChildren(new Option('-', ''), ...sk.nodes.map((n, i) => new Option(`${i}`, `${i}`)));
  es.replaceChildren(new Option('-', ''), ...sk.edges.map((e, j) => new Option(`${j}: ${e.source}-${e.target}`, `${j}`)));
  ns.value = sel && sel.kind === 'node' ? `${sel.index}` : '';
  es.value = sel && sel.kind === 'edge' ? `${sel.index}` : '';
}

function fillInspector() {
  const sel = studio.selected, sk = studio.skeleton;
  const isNode = sel && sel.kind === 'node', isEdge = sel && sel.kind === 'edge';
  $('node-panel').disabled = !isNode;
  $('edge-panel').disabled = !isEdge;
  const fmt = (v) => (v == null ? '' : String(Math.round(v * 10000) / 10000));
  for (const f of ['x', 'y', 'z', 'size']) $(`node-${f}`).value = isNode ? fmt(sk.nodes[sel.index][f]) : '';
  if (isEdge) {
    const e = sk.edges[sel.index];
    $('edge-type').value = e.type;
    $('edge-operator').value = e.operator || 'link';
    $('edge-operator').disabled = e.type !== 'virtual';
  }
}

// ---------- 2-D overlay on the sketch ----------
// Camera frame to pixels (docs/frames.md): column = (x + 1) / 2 (W - 1), row = (1 - y') / 2 (H - 1),
// y' = y W / H, so that pixels stay square.
function toPixel(x, y, w, h) {
  return [((x + 1) / 2) * (w - 1), ((1 - y * (w / h)) / 2) * (h - 1)];
}

function drawOverlay() {
  const svg = $('overlay');
  const img = $('sketch-img');
  const w = img.naturalWidth || 750, h = img.naturalHeight || 750;
  svg.setAttribute('viewBox', `0 0 ${w} ${h}`);
  const ns = 'http://www.w3.org/2000/svg';
  const parts = [];
  const sk = studio.skeleton, sel = studio.selected;
  sk.edges.forEach((e, j) => {
    const a = sk.nodes[e.source], b = sk.nodes[e.target];
    if (!a || !b) return;
    const [x1, y1] = toPixel(a.x, a.y, w, h), [x2, y2] = toPixel(b.x, b.y, w, h);
    const l = document.createElementNS(ns, 'line');
    Object.entries({ x1, y1, x2, y2 }).forEach(([k, v]) => l.setAttribute(k, v));
    const colour = e.type === 'virtual' ? OPERATOR_COLOURS[e.operator || 'link'] : SOLID_COLOUR;
    l.setAttribute('stroke', '#' + colour.toString(16).padStart(6, '0'));
    l.setAttribute('stroke-width', sel && sel.kind === 'edge' && sel.index === j ? 7 : 4);
    if (e.type === 'virtual') l.setAttribute('stroke-dasharray', '14 8');
    l.addEventListener('click', (ev) => { ev.stopPropagation(); select('edge', j); });
    parts.push(l);
  });
  sk.nodes.forEach((n, i) => {
    const [cx, cy] = toPixel(n.x, n.y, w, h);
    const c = document.createElementNS(ns, 'circle');
    c.setAttribute('cx', cx); c.setAttribute('cy', cy);
    c.setAttribute('r', Math.max(5, ((n.size || 0.02) * (w - 1)) / 2));
    c.setAttribute('fill', sel && sel.kind === 'node' && sel.index === i ? 'rgba(255,190,0,.55)' : 'rgba(220,60,40,.35)');
    c.setAttribute('stroke', '#c0392b');
    c.setAttribute('stroke-width', 2);
    c.addEventListener('click', (ev) => { ev.stopPropagation(); select('node', i); });
    const t = document.createElementNS(ns, 'text');
    t.setAttribute('x', cx + 8); t.setAttribute('y', cy - 8);
    t.setAttribute('font-size', Math.max(14, w / 40)); t.setAttribute('fill', '#7a1d12');
    t.textContent = i;
    parts.push(c, t);
  });
  svg.replaceChildren(...parts);
}

// ---------- 3-D view ----------
const viewport = $('viewport');
const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
renderer.setPixelRatio(window.devicePixelRatio);
viewport.appendChild(renderer.domElement);
const scene = new THREE.Scene();
scene.background = new THREE.Color(0xe9ecef);
const camera = new THREE.PerspectiveCamera(35, 1, 0.01, 100);
camera.position.set(0, 0, 4);
scene.add(new THREE.HemisphereLight(0xffffff, 0x8090a0, 1.6));
const sun = new THREE.DirectionalLight(0xffffff, 1.6);
sun.position.set(2, 3, 4);
scene.add(sun);
const orbit = new OrbitControls(camera, renderer.domElement);
orbit.enableDamping = false;
const transform = new TransformControls(camera, renderer.domElement);
transform.setSize(0.8);
scene.add(transform.getHelper());
const skeletonGroup = new THREE.Group();
scene.add(skeletonGroup);
const surfaceGroup = new THREE.Group();
const shellGroup = new THREE.Group();
shellGroup.visible = false;
scene.add(surfaceGroup, shellGroup);
// Slightly see-through, so that the skeleton inside stays visible and pickable.
const surfaceMaterial = new THREE.MeshStandardMaterial({ color: 0xd9dce6, roughness: 0.55, metalness: 0.05, side: THREE.DoubleSide, transparent: true, opacity: 0.72, depthWrite: false });
const shellMaterial = new THREE.MeshStandardMaterial({ color: 0x9aa3b5, roughness: 0.6, transparent: true, opacity: 0.45, side: THREE.DoubleSide, depthWrite: false });
const sphereGeometry = new THREE.SphereGeometry(1, 20, 14);
const cylinderGeometry = new THREE.CylinderGeometry(1, 1, 1, 10);
let nodeMeshes = [], edgeMeshes = [];
let dragStart = null;

function resize() {
  const w = viewport.clientWidth || 1, h = viewport.clientHeight || 1;
  renderer.setSize(w, h, false);
  renderer.domElement.style.width = '100%';
  renderer.domElement.style.height = '100%';
  camera.aspect = w / h;
  camera.updateProjectionMatrix();
}
new ResizeObserver(resize).observe(viewport);

function edgeTransform(mesh, a, b, radius) {
  const pa = new THREE.Vector3(a.x, a.y, a.z), pb = new THREE.Vector3(b.x, b.y, b.z);
  const d = pb.clone().sub(pa);
  mesh.position.copy(pa.clone().add(pb).multiplyScalar(0.5));
  mesh.scale.set(radius, Math.max(d.length(), 1e-6), radius);
  mesh.quaternion.setFromUnitVectors(new THREE.Vector3(0, 1, 0), d.normalize());
}

function drawSkeleton3d() {
  const sk = studio.skeleton, sel = studio.selected;
  const keepDragging = transform.dragging;
  if (!keepDragging) transform.detach();
  skeletonGroup.clear();
  nodeMeshes = sk.nodes.map((n, i) => {
    const selected = sel && sel.kind === 'node' && sel.index === i;
    const m = new THREE.Mesh(sphereGeometry, new THREE.MeshStandardMaterial({
      color: selected ? 0xffb300 : 0xd0452f, transparent: true, opacity: 0.85 }));
    m.position.set(n.x, n.y, n.z);
    m.scale.setScalar(Math.max(0.015, 0.45 * (n.size || 0.05)));
    m.userData = { kind: 'node', index: i };
    skeletonGroup.add(m);
    return m;
  });
  edgeMeshes = sk.edges.map((e, j) => {
    const a = sk.nodes[e.source], b = sk.nodes[e.target];
    const selected = sel && sel.kind === 'edge' && sel.index === j;
    const colour = selected ? 0xffb300 : e.type === 'virtual' ? OPERATOR_COLOURS[e.operator || 'link'] : SOLID_COLOUR;
    const m = new THREE.Mesh(cylinderGeometry, new THREE.MeshStandardMaterial({ color: colour }));
    if (a && b) edgeTransform(m, a, b, selected ? 0.014 : 0.009);
    m.userData = { kind: 'edge', index: j };
    skeletonGroup.add(m);
    return m;
  });
  if (sel && sel.kind === 'node' && nodeMeshes[sel.index] && !keepDragging) transform.attach(nodeMeshes[sel.index]);
}

// A drag moves the node live; one undo step per drag.
transform.addEventListener('dragging-changed', (ev) => {
  orbit.enabled = !ev.value;
  if (ev.value) {
    dragStart = snapshot();
  } else if (dragStart) {
    const moved = snapshot() !== dragStart;
    if (moved) {
      undoStack.push(dragStart);
      redoStack = [];
    }
    dragStart = null;
    changed();
  }
});
transform.addEventListener('objectChange', () => {
  const sel = studio.selected;
  if (!sel || sel.kind !== 'node') return;
  const p = nodeMeshes[sel.index].position;
  Object.assign(studio.skeleton.nodes[sel.index], { x: round(p.x), y: round(p.y), z: round(p.z) });
  const sk = studio.skeleton;
  sk.edges.forEach((e, j) => {
    if (e.source === sel.index || e.target === sel.index) edgeTransform(edgeMeshes[j], sk.nodes[e.source], sk.nodes[e.target], 0.009);
  });
  drawOverlay();
  fillInspector();
});
const round = (v) => Math.round(v * 10000) / 10000;

// Click picking (a press and release without moving: orbiting is not a click).
const raycaster = new THREE.Raycaster();
let downAt = null;
renderer.domElement.addEventListener('pointerdown', (ev) => { downAt = [ev.clientX, ev.clientY]; });
renderer.domElement.addEventListener('pointerup', (ev) => {
  if (!downAt || Math.hypot(ev.clientX - downAt[0], ev.clientY - downAt[1]) > 4 || transform.dragging) return;
  const r = renderer.domElement.getBoundingClientRect();
  const p = new THREE.Vector2(((ev.clientX - r.left) / r.width) * 2 - 1, -((ev.clientY - r.top) / r.height) * 2 + 1);
  raycaster.setFromCamera(p, camera);
  const hit = raycaster.intersectObjects([...nodeMeshes, ...edgeMeshes], false)[0];
  if (hit) select(hit.object.userData.kind, hit.object.userData.index);
  else if (!transform.axis) select(null, null);
});

// Page pixels of a camera-frame point in the 3-D view (for tests that drag with the mouse).
studio.project = (x, y, z) => {
  const v = new THREE.Vector3(x, y, z).project(camera);
  const r = renderer.domElement.getBoundingClientRect();
  return [r.left + ((v.x + 1) / 2) * r.width, r.top + ((1 - v.y) / 2) * r.height];
};

function frameSkeleton() {
  const sk = studio.skeleton;
  if (!sk.nodes.length) return;
  const box = new THREE.Box3();
  sk.nodes.forEach((n) => box.expandByPoint(new THREE.Vector3(n.x, n.y, n.z)));
  const c = box.getCenter(new THREE.Vector3()), r = Math.max(box.getSize(new THREE.Vector3()).length() / 2, 0.3);
  orbit.target.copy(c);
  camera.position.set(c.x, c.y, c.z + r / Math.tan((camera.fov * Math.PI) / 360) * 1.25);
  camera.updateProjectionMatrix();
}

function animate() {
  orbit.update();
  renderer.render(scene, camera);
  requestAnimationFrame(animate);
}

// ---------- surfaces ----------
const gltf = new GLTFLoader();

function loadMesh(url, material) {
  return new Promise((resolve, reject) => {
    gltf.load(url, (g) => {
      const group = new THREE.Group();
      g.scene.traverse((o) => {
        if (o.isMesh) {
          o.geometry.computeVertexNormals();
          o.material = material;
          group.add(o.clone());
        }
      });
      resolve(group);
    }, undefined, (err) => reject(new Error(`could not load ${url}: ${err.message || err}`)));
  });
}

function triangles(group) {
  let n = 0;
  group.traverse((o) => { if (o.isMesh) n += (o.geometry.index ? o.geometry.index.count : o.geometry.attributes.position.count) / 3; });
  return n;
}

function showReport(report) {
  const yes = (v) => (v ? '<span class="good">yes</span>' : '<span class="bad">no</span>');
  const num = (v, d = 4) => (v == null ? '-' : Number(v).toPrecision(d));
  const exp = report.expected || {};
  const match = (k) => (exp[k] == null || exp[k] === report[k] ? '' : ` <span class="bad">(expected ${exp[k]})</span>`);
  const rel = report.relaxation || {}, mc = report.mean_curvature || {}, solid = report.solid || {};
  const repairs = [
    ...(report.repair || []).map((a) => `${a.action}${a.nodes ? ' nodes ' + a.nodes.join(',') : ''}${a.edges ? ' edges ' + a.edges.join(',') : ''}: ${a.detail || ''}`),
    ...(report.repairs || []).map((a) => `${a.repair} to step ${a.to_iteration}: ${a.reason}`),
  ];
  const rows = [
    ['genus', `${report.genus}${match('genus')}`],
    ['boundary loops', `${report.boundary_loops}${match('boundary_loops')}`],
    ['components', `${report.components}${match('components')}`],
    ['edge-manifold', yes(report.edge_manifold)],
    ['shell watertight', yes(solid.watertight)],
    ['area', num(report.area)],
    ['mean curvature', `${num(mc.initial, 3)} &rarr; ${num(mc.final, 3)}`],
    ['relaxation', `${rel.stopped} after ${rel.iterations} steps`],
    ['shell', `${solid.method || ''}, thickness ${num(solid.thickness, 3)}`],
    ['faces', `${report.faces}`],
    ['seconds', num(report.seconds, 3)],
    ['repairs', repairs.length ? repairs.map(escapeHtml).join('<br>') : 'none'],
  ];
  $('report').innerHTML = '<table>' + rows.map(([k, v]) => `<tr><td>${k}</td><td>${v}</td></tr>`).join('') + '</table>';
}

function escapeHtml(s) {
  return String(s).replace(/[&<>"]/g, (c) => ({ '&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;' }[c]));
}

function showDownloads(files) {
  const order = [['3DM', 'surface.3dm'], ['GLB', 'surface.glb'], ['OBJ', 'surface.obj'], ['STL', 'surface.stl'],
    ['PLY', 'surface.ply'], ['shell GLB', 'solid.glb'], ['shell OBJ', 'solid.obj'], ['shell STL', 'solid.stl'],
    ['shell PLY', 'solid.ply'], ['skeleton JSON', 'skeleton.json'], ['report JSON', 'report.json']];
  const box = $('downloads');
  box.replaceChildren(...order.filter(([, n]) => files[n]).map(([label, n]) => {
    const a = document.createElement('a');
    a.href = files[n];
    a.download = n;
    a.textContent = label;
    a.dataset.file = n;
    return a;
  }));
}

let elapsedTimer = null;
function busy(on, what) {
  $('progress').hidden = !on;
  $('decode').disabled = on || !studio.skeleton.nodes.length;
  clearInterval(elapsedTimer);
  if (on) {
    const t0 = performance.now();
    $('elapsed').textContent = `${what} ...`;
    elapsedTimer = setInterval(() => { $('elapsed').textContent = `${what} ${((performance.now() - t0) / 1000).toFixed(1)} s`; }, 100);
  }
}

async function decode() {
  const t0 = performance.now();
  const thickness = $('thickness').value.trim();
  const body = {
    skeleton: studio.skeleton,
    alpha: parseFloat($('alpha').value),
    thickness: thickness === '' ? null : parseFloat(thickness),
    repair: $('repair').checked,
  };
  busy(true, 'decoding');
  say('decoding ...');
  try {
    const res = await api('/api/decode', { method: 'POST', headers: { 'Content-Type': 'application/json' }, body: JSON.stringify(body) });
    const [surface, shell] = await Promise.all([loadMesh(res.files['surface.glb'], surfaceMaterial), loadMesh(res.files['solid.glb'], shellMaterial)]);
    surfaceGroup.clear(); surfaceGroup.add(surface);
    shellGroup.clear(); shellGroup.add(shell);
    studio.shown = { surface: triangles(surface), shell: triangles(shell) };
    renderer.render(scene, camera);
    studio.timings.decode = performance.now() - t0;
    const fixes = (res.report.repair || []).length;
    if (fixes) {
      // The surface is that of the repaired skeleton: show that one (Undo returns to the one sent).
      setSkeleton(res.skeleton, { keepSelection: true });
      frameSkeleton();
    }
    studio.lastFiles = res.files;
    studio.lastReport = res.report;
    studio.decodes += 1;
    showReport(res.report);
    showDownloads(res.files);
    $('stale').hidden = true;
    $('elapsed').textContent = `decoded in ${(studio.timings.decode / 1000).toFixed(2)} s`;
    say(fixes ? `decoded the repaired skeleton: ${fixes} change(s), listed in the report; Undo returns to yours` : 'decoded');
  } catch (e) {
    $('elapsed').textContent = '';
    say(e.message, true);
  } finally {
    busy(false);
  }
}

// ---------- sketches and the model ----------
let currentImage = null;   // a Blob

function showImage(blob) {
  currentImage = blob;
  const img = $('sketch-img');
  img.onload = () => { drawOverlay(); };
  img.src = URL.createObjectURL(blob);
  img.hidden = false;
  $('drop-hint').hidden = true;
  $('predict').disabled = studio.model == null;
}

async function predict() {
  if (!currentImage) return;
  if (studio.model == null) { say('no model loaded; see the line at the top', true); return; }
  const t0 = performance.now();
  const form = new FormData();
  form.append('image', currentImage, currentImage.name || 'sketch.png');
  busy(true, 'reading the sketch');
  $('predict').disabled = true;
  say('reading the sketch ...');
  try {
    const res = await api('/api/predict', { method: 'POST', body: form });
    $('description').textContent = res.text;
    $('description').classList.remove('muted');
    newSkeleton(res.skeleton);
    studio.timings.predict = performance.now() - t0;
    $('elapsed').textContent = `read in ${(studio.timings.predict / 1000).toFixed(2)} s`;
    say(`model output ${res.status}: ${res.skeleton.nodes.length} nodes, ${res.skeleton.edges.length} edges`);
  } catch (e) {
    $('elapsed').textContent = '';
    say(e.message, true);
  } finally {
    busy(false);
    $('predict').disabled = studio.model == null;
  }
}

async function pickTestImage(name) {
  if (!name) return;
  try {
    const res = await fetch(`/api/images/${encodeURIComponent(name)}`);
    if (!res.ok) throw new Error((await res.json()).error);
    const blob = await res.blob();
    showImage(new File([blob], name, { type: blob.type }));
    if (studio.model != null) await predict();
  } catch (e) { say(e.message, true); }
}

function takeFile(file) {
  if (!file) return;
  if (!/^image\/(png|jpeg)$/.test(file.type)) { say(`${file.name}: give a PNG or JPEG sketch`, true); return; }
  showImage(file);
  if (studio.model != null) predict();
}

// ---------- files ----------
function saveJson() {
  const blob = new Blob([JSON.stringify(studio.skeleton, null, 2) + '\n'], { type: 'application/json' });
  const a = document.createElement('a');
  a.href = URL.createObjectURL(blob);
  a.download = 'skeleton.json';
  a.click();
  setTimeout(() => URL.revokeObjectURL(a.href), 1000);
}

async function loadJson(file) {
  try {
    const obj = JSON.parse(await file.text());
    if (!obj || !Array.isArray(obj.nodes) || !Array.isArray(obj.edges)) throw new Error('a skeleton JSON object has "nodes" and "edges" lists (docs/skeleton.md)');
    newSkeleton(obj);
    say(`${file.name}: ${obj.nodes.length} nodes, ${obj.edges.length} edges`);
  } catch (e) { say(`${file.name}: ${e.message}`, true); }
}

// ---------- wiring ----------
function wire() {
  $('drop').addEventListener('click', () => $('sketch-file').click());
  $('sketch-file').addEventListener('change', (ev) => takeFile(ev.target.files[0]));
  $('drop').addEventListener('dragover', (ev) => { ev.preventDefault(); $('drop').classList.add('over'); });
  $('drop').addEventListener('dragleave', () => $('drop').classList.remove('over'));
  $('drop').addEventListener('drop', (ev) => { ev.preventDefault(); $('drop').classList.remove('over'); takeFile(ev.dataTransfer.files[0]); });
  $('test-image').addEventListener('change', (ev) => pickTestImage(ev.target.value));
  $('predict').addEventListener('click', predict);
  $('example').addEventListener('change', (ev) => {
    const ex = examples.find((e) => e.name === ev.target.value);
    if (ex) { newSkeleton(ex.skeleton, ex.name); say(`example ${ex.name}`); }
  });
  $('load').addEventListener('click', () => $('load-file').click());
  $('load-file').addEventListener('change', (ev) => { if (ev.target.files[0]) loadJson(ev.target.files[0]); ev.target.value = ''; });
  $('save').addEventListener('click', saveJson);
  $('undo').addEventListener('click', undo);
  $('redo').addEventListener('click', redo);
  $('add-node').addEventListener('click', addNode);
  $('add-edge').addEventListener('click', () => {
    if (!studio.selected || studio.selected.kind !== 'node') return;
    connecting = { from: studio.selected.index };
    $('add-edge').classList.add('active');
    say(`click the node to join to node ${connecting.from}`);
  });
  $('delete').addEventListener('click', deleteSelected);
  $('node-select').addEventListener('change', (ev) => select('node', ev.target.value === '' ? null : +ev.target.value));
  $('edge-select').addEventListener('change', (ev) => select('edge', ev.target.value === '' ? null : +ev.target.value));
  for (const f of ['x', 'y', 'z', 'size']) $(`node-${f}`).addEventListener('change', (ev) => editNode(f, parseFloat(ev.target.value)));
  $('edge-type').addEventListener('change', (ev) => editEdge('type', ev.target.value));
  $('edge-operator').addEventListener('change', (ev) => editEdge('operator', ev.target.value));
  $('alpha').addEventListener('input', (ev) => { $('alpha-value').textContent = Number(ev.target.value).toFixed(2); });
  $('decode').addEventListener('click', decode);
  $('show-skeleton').addEventListener('change', (ev) => { skeletonGroup.visible = ev.target.checked; transform.getHelper().visible = ev.target.checked; });
  $('show-surface').addEventListener('change', (ev) => { surfaceGroup.visible = ev.target.checked; });
  $('show-shell').addEventListener('change', (ev) => { shellGroup.visible = ev.target.checked; });
  window.addEventListener('keydown', (ev) => {
    if (ev.target.tagName === 'INPUT' || ev.target.tagName === 'SELECT') return;
    const mod = ev.ctrlKey || ev.metaKey;
    if (mod && ev.key.toLowerCase() === 'z') { ev.preventDefault(); ev.shiftKey ? redo() : undo(); }
    else if (mod && ev.key.toLowerCase() === 'y') { ev.preventDefault(); redo(); }
    else if (ev.key === 'Delete' || ev.key === 'Backspace') deleteSelected();
    else if (ev.key === 'Escape') select(null, null);
  });
}

let examples = [];
async function start() {
  wire();
  resize();
  animate();
  const [health, ex, imgs] = await Promise.all([
    api('/api/health').catch((e) => ({ error: e.message })),
    api('/api/examples').catch(() => ({ examples: [] })),
    api('/api/images').catch(() => ({ images: [] })),
  ]);
  examples = ex.examples;
  $('example').append(...examples.map((e) => new Option(e.name, e.name)));
  $('test-image').append(...imgs.images.map((n) => new Option(n, n)));
  showHealth(health);
  changed();
  studio.ready = true;
  studio.timings.interactive = performance.now();
  document.body.dataset.ready = '1';
  if (health.model_state === 'loading') pollHealth();
}

function showHealth(h) {
  const line = $('model-line');
  studio.model = h.model_state === 'ready' ? h.model : null;
  if (h.error) line.textContent = `server: ${h.error}`;
  else if (h.model_state === 'ready') line.textContent = `model: ${h.model}`;
  else if (h.model_state === 'loading') line.textContent = `loading the model ${h.model} ...`;
  else line.textContent = h.hint || 'no model';
  line.className = h.model_state === 'ready' ? '' : 'muted';
  $('predict').disabled = studio.model == null || !currentImage;
}

async function pollHealth() {
  for (;;) {
    await new Promise((r) => setTimeout(r, 1000));
    const h = await api('/api/health').catch((e) => ({ error: e.message }));
    showHealth(h);
    if (h.model_state !== 'loading') return;
  }
}

start();
