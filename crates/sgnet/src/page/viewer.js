// sgnet page viewer (issue 30): the clouds and lines of #sgnet-data drawn with three.js.
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';

const data = JSON.parse(document.getElementById('sgnet-data').textContent);
const bytes = (s) => {
  const bin = atob(s);
  const u = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) u[i] = bin.charCodeAt(i);
  return u.buffer;
};
const matrix = (rows) => new THREE.Matrix4().set(...rows);

const view = document.getElementById('view');
let renderer;
try {
  renderer = new THREE.WebGLRenderer({ antialias: false, preserveDrawingBuffer: true });
} catch (e) {
  throw new Error('WebGL is not available in this browser (' + e.message + ')');
}
renderer.setPixelRatio(window.devicePixelRatio || 1);
view.appendChild(renderer.domElement);
const scene = new THREE.Scene();
scene.background = new THREE.Color('#ffffff');
const camera = new THREE.PerspectiveCamera(50, 1, 0.01, 1000);
camera.up.set(0, 0, 1);
const controls = new OrbitControls(camera, renderer.domElement);
controls.screenSpacePanning = true;

let state = data.state;
const fromHash = decodeURIComponent(location.hash.replace(/^#(state=)?/, ''));
if (data.states.indexOf(fromHash) >= 0) state = data.states.indexOf(fromHash);
let pointSize = 2;

const clouds = data.clouds.map((c) => {
  const q = new Uint16Array(bytes(c.q));
  const pos = new Float32Array(q.length);
  for (let i = 0; i < q.length; i++) pos[i] = c.origin[i % 3] + q[i] * c.step[i % 3];
  const g = new THREE.BufferGeometry();
  g.setAttribute('position', new THREE.BufferAttribute(pos, 3));
  g.computeBoundingSphere();
  g.computeBoundingBox();
  const m = new THREE.PointsMaterial({ color: new THREE.Color(c.colour), size: pointSize, sizeAttenuation: false });
  const obj = new THREE.Points(g, m);
  obj.matrixAutoUpdate = false;
  scene.add(obj);
  return { meta: c, obj, poses: c.poses.map(matrix) };
});
const poseOf = (k, s) => clouds[k].poses[clouds[k].poses.length === 1 ? 0 : s];

const lines = data.lines.map((l) => {
  const a = new Float32Array(bytes(l.a));
  const b = new Float32Array(bytes(l.b));
  const g = new THREE.BufferGeometry();
  g.setAttribute('position', new THREE.BufferAttribute(new Float32Array(a.length * 2), 3));
  // on top of the points, as in the PNGs: the pose graph runs between centres inside the scans
  const opts = { color: new THREE.Color(l.colour), transparent: l.opacity < 1, opacity: l.opacity, depthTest: false };
  const m = l.dashed ? new THREE.LineDashedMaterial({ ...opts, dashSize: 1, gapSize: 1 }) : new THREE.LineBasicMaterial(opts);
  const obj = new THREE.LineSegments(g, m);
  obj.visible = l.visible;
  obj.frustumCulled = false;
  obj.renderOrder = 1;
  scene.add(obj);
  return { meta: l, obj, a, b, n: a.length / 3 };
});

function applyState() {
  clouds.forEach((c, k) => {
    c.obj.matrix.copy(poseOf(k, state));
    c.obj.matrixWorldNeedsUpdate = true;
  });
  const v = new THREE.Vector3();
  lines.forEach((l) => {
    const out = l.obj.geometry.attributes.position.array;
    const ends = [l.a, l.b];
    for (let e = 0; e < 2; e++) {
      const k = l.meta.moves[e];
      const t = k === null ? null : poseOf(k, state);
      for (let i = 0; i < l.n; i++) {
        v.set(ends[e][3 * i], ends[e][3 * i + 1], ends[e][3 * i + 2]);
        if (t) v.applyMatrix4(t);
        out.set([v.x, v.y, v.z], 6 * i + 3 * e);
      }
    }
    l.obj.geometry.attributes.position.needsUpdate = true;
    l.obj.geometry.computeBoundingSphere();
    if (l.meta.dashed) l.obj.computeLineDistances();
  });
  document.querySelectorAll('#states button').forEach((b, i) => b.classList.toggle('on', i === state));
  document.body.setAttribute('data-state', data.states[state]);
}

function bounds() {
  const box = new THREE.Box3();
  clouds.forEach((c, k) => {
    if (!c.obj.visible) return;
    box.union(c.obj.geometry.boundingBox.clone().applyMatrix4(poseOf(k, state)));
  });
  return box.isEmpty() ? new THREE.Box3(new THREE.Vector3(-1, -1, -1), new THREE.Vector3(1, 1, 1)) : box;
}

function resetView() {
  const sphere = bounds().getBoundingSphere(new THREE.Sphere());
  const r = Math.max(sphere.radius, 1e-6);
  // the box's sphere is loose: come a little closer than it would need
  const dist = (0.8 * r) / Math.sin((camera.fov * Math.PI) / 360);
  const dir = new THREE.Vector3(0.55, -0.65, 0.5).normalize();
  camera.position.copy(sphere.center).addScaledVector(dir, dist);
  camera.near = dist / 1000;
  camera.far = dist * 10;
  camera.updateProjectionMatrix();
  controls.target.copy(sphere.center);
  controls.update();
  lines.forEach((l) => {
    if (l.meta.dashed) Object.assign(l.obj.material, { dashSize: r / 60, gapSize: r / 90 });
  });
}

function setSize(s) {
  pointSize = Math.min(Math.max(s, 1), 12);
  clouds.forEach((c) => (c.obj.material.size = pointSize));
  const input = document.getElementById('size');
  if (input) input.value = pointSize;
}

function el(tag, attrs, text) {
  const e = document.createElement(tag);
  Object.entries(attrs || {}).forEach(([k, v]) => e.setAttribute(k, v));
  if (text !== undefined) e.textContent = text;
  return e;
}

function buildControls() {
  const box = document.getElementById('controls');
  const shown = data.shown === data.total
    ? `all ${data.total.toLocaleString('en')} points shown`
    : `${data.shown.toLocaleString('en')} of ${data.total.toLocaleString('en')} points shown (voxel-decimated to the page's budget)`;
  box.appendChild(el('p', { id: 'counts' }, shown));
  if (data.states.length > 1) {
    const s = el('div', { id: 'states' });
    data.states.forEach((name, i) => {
      const b = el('button', { title: `key ${i + 1}` }, `${i + 1} ${name}`);
      b.onclick = () => { state = i; applyState(); };
      s.appendChild(b);
    });
    box.appendChild(s);
  }
  const layers = el('div', { id: 'layers' });
  const toggle = (obj, label, colour, extra) => {
    const row = el('label');
    const cb = el('input', { type: 'checkbox' });
    cb.checked = obj.visible;
    cb.onchange = () => { obj.visible = cb.checked; };
    obj.userData.checkbox = cb;
    row.append(cb, el('span', { class: 'swatch', style: `background:${colour}` }), ` ${label}`);
    if (extra) row.append(el('span', { class: 'dim' }, ` ${extra}`));
    layers.appendChild(row);
  };
  clouds.forEach((c) => toggle(c.obj, c.meta.name, c.meta.colour,
    c.meta.shown === c.meta.total ? `${c.meta.total}` : `${c.meta.shown} of ${c.meta.total}`));
  lines.forEach((l) => toggle(l.obj, l.meta.name, l.meta.colour));
  box.appendChild(layers);
  const size = el('label', {}, 'point size ');
  const input = el('input', { id: 'size', type: 'range', min: 1, max: 12, step: 1, value: pointSize });
  input.oninput = () => setSize(Number(input.value));
  size.appendChild(input);
  const reset = el('button', {}, 'reset view (r)');
  reset.onclick = resetView;
  box.append(size, reset);
  const keys = [
    data.states.length > 1 ? `1–${data.states.length}: ${data.states.join(' / ')}` : null,
    lines.length ? 'c: correspondences / edges on or off' : null,
    '+ / −: point size', 'r: reset view', 'h: hide this panel',
    'drag: orbit · right-drag or shift-drag: pan · wheel: zoom',
  ].filter(Boolean);
  const ul = el('ul', { id: 'keys' });
  keys.forEach((k) => ul.appendChild(el('li', {}, k)));
  box.append(el('h2', {}, 'keys'), ul);
}

window.addEventListener('keydown', (e) => {
  if (e.target instanceof HTMLInputElement && e.target.type !== 'checkbox') return;
  const n = Number(e.key);
  if (n >= 1 && n <= data.states.length) { state = n - 1; applyState(); }
  else if (e.key === 'r') resetView();
  else if (e.key === '+' || e.key === '=') setSize(pointSize + 1);
  else if (e.key === '-' || e.key === '_') setSize(pointSize - 1);
  else if (e.key === 'h') { document.getElementById('panel').classList.toggle('hidden'); resize(); }
  else if (e.key === 'c') {
    const on = !lines.some((l) => l.obj.visible);
    lines.forEach((l) => { l.obj.visible = on; l.obj.userData.checkbox.checked = on; });
  }
});

function resize() {
  // the panel's width changed the view's (h)
  const w = Math.max(view.clientWidth, 1), h = Math.max(view.clientHeight, 1);
  renderer.setSize(w, h);
  camera.aspect = w / h;
  camera.updateProjectionMatrix();
}
window.addEventListener('resize', resize);

// drawn on demand (orbit, toggles, states), not in a loop: idle pages cost no CPU
const render = () => renderer.render(scene, camera);
controls.addEventListener('change', render);
document.getElementById('controls').addEventListener('input', render);
document.getElementById('controls').addEventListener('click', render);
document.getElementById('controls').addEventListener('change', render);
window.addEventListener('keydown', render);
window.addEventListener('resize', render);

buildControls();
applyState();
resize();
resetView();
render();
const drawn = lines.reduce((s, l) => s + (l.obj.visible ? l.n : 0), 0);
document.body.setAttribute('data-points', String(data.shown));
document.body.setAttribute('data-lines', String(drawn));
document.body.setAttribute('data-ready-ms', String(Math.round(performance.now())));
document.body.setAttribute('data-ready', '1');
