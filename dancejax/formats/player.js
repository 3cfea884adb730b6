// dancejax/player.js: the dance player of dancejax.view: inlined into every page, after an import map that
// maps 'three' and 'three/addons/controls/OrbitControls.js' to the vendored three.js
// (data: URLs). Reads the <script id="dance-meta"> JSON and the <script id="dance-pose">
// base64 frames (layout: dancejax/view.py, encode_pose), and the song from
// <script id="dance-audio">.
//
// Test hooks on <body>: data-state ("loading", "playing", "paused", "error"; live:
// "waiting", "live"), data-time (s), data-frame, and while paused data-joints (JSON,
// every joint's world position in the file's units); live: data-received (frames).
//
// Live mode (meta.live, a WebSocket path on this page's host: dancejax.live --serve):
// the one frame in the page stands until frames arrive as JSON {frame, time, root [3],
// quats [4 J] wxyz}; each replaces it and is drawn. No slider; it reconnects.
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';

const body = document.body;
const $ = (id) => document.getElementById(id);

function fail(message) {
  body.dataset.state = 'error';
  body.dataset.error = message;
  const box = $('message');
  box.textContent = message;
  box.hidden = false;
}

window.addEventListener('error', (e) => fail(`The player failed: ${e.message}`));

function base64Bytes(text) {
  const s = atob(text.replace(/\s+/g, ''));
  const out = new Uint8Array(s.length);
  for (let i = 0; i < s.length; i++) out[i] = s.charCodeAt(i);
  return out;
}

// ------------------------------------------------------------------------ the frames

const meta = JSON.parse($('dance-meta').textContent);
const J = meta.names.length;
const F = meta.frames;
const fps = meta.fps;
const duration = (F - 1) / fps;

function decodePose(bytes) {
  // Per frame 5 + 3 J little-endian int16: root x y z, camera target x z (each
  // lo + (v + 32768) * step), then per joint the "smallest three" of its quaternion: the
  // other three components (wxyz order, the largest left out) * sqrt(2) * 16383, doubled,
  // with the largest one's index in the low bits of the first two.
  const view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  const per = 5 + 3 * J;
  if (bytes.byteLength !== 2 * per * F) throw new Error('the frames are cut short');
  const root = new Float32Array(3 * F), target = new Float32Array(2 * F);
  const quats = new Float32Array(4 * J * F);  // three.js order: x y z w
  const lo = meta.root.lo, step = meta.root.step;
  const wxyz = [0, 0, 0, 0];
  const toThree = [3, 0, 1, 2];  // wxyz index -> xyzw slot
  let k = 0;
  for (let f = 0; f < F; f++) {
    for (let a = 0; a < 3; a++) root[3 * f + a] = lo[a] + (view.getInt16(2 * k++, true) + 32768) * step[a];
    for (let a = 0; a < 2; a++) target[2 * f + a] = lo[2 * a] + (view.getInt16(2 * k++, true) + 32768) * step[2 * a];
    for (let j = 0; j < J; j++) {
      const c0 = view.getInt16(2 * k, true), c1 = view.getInt16(2 * k + 2, true), c2 = view.getInt16(2 * k + 4, true);
      k += 3;
      const big = (c0 & 1) | ((c1 & 1) << 1);
      const s = Math.SQRT1_2 / 16383;
      const o = [(c0 >> 1) * s, (c1 >> 1) * s, (c2 >> 1) * s];
      const w = Math.sqrt(Math.max(0, 1 - o[0] * o[0] - o[1] * o[1] - o[2] * o[2]));
      for (let i = 0, n = 0; i < 4; i++) wxyz[i] = i === big ? w : o[n++];
      const base = 4 * (f * J + j);
      for (let i = 0; i < 4; i++) quats[base + toThree[i]] = wxyz[i];
    }
  }
  return { root, target, quats };
}

// ------------------------------------------------------------------------ the scene

let renderer;
try {
  renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
} catch (e) {
  fail('This browser cannot draw 3D (WebGL is off or missing).');
  throw e;
}
const { root, target, quats } = decodePose(base64Bytes($('dance-pose').textContent));
renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
renderer.shadowMap.enabled = true;
renderer.shadowMap.type = THREE.PCFSoftShadowMap;
$('stage').appendChild(renderer.domElement);

const H = meta.height;
const scene = new THREE.Scene();
scene.background = new THREE.Color(meta.colours.sky);
scene.fog = new THREE.Fog(meta.colours.sky, 7 * H, 18 * H);

const hemi = new THREE.HemisphereLight(0xffffff, 0x8a877f, 2.4);
scene.add(hemi);
const sun = new THREE.DirectionalLight(0xffffff, 2.2);
sun.castShadow = true;
sun.shadow.mapSize.set(1024, 1024);
Object.assign(sun.shadow.camera, { left: -1.5 * H, right: 1.5 * H, top: 1.5 * H, bottom: -1.5 * H, near: 0.1 * H, far: 8 * H });
sun.shadow.bias = -0.0005;
scene.add(sun, sun.target);

const floorY = meta.floor;
const floorSize = meta.floorSize;
const floor = new THREE.Mesh(new THREE.PlaneGeometry(floorSize, floorSize),
  new THREE.MeshStandardMaterial({ color: meta.colours.floor, roughness: 1 }));
floor.rotation.x = -Math.PI / 2;
floor.position.set(meta.floorCentre[0], floorY, meta.floorCentre[1]);
floor.receiveShadow = true;
scene.add(floor);
const grid = new THREE.GridHelper(floorSize, Math.max(1, Math.round(floorSize / meta.gridStep)),
  meta.colours.grid, meta.colours.grid);
grid.position.set(meta.floorCentre[0], floorY + 0.001 * H, meta.floorCentre[1]);
scene.add(grid);

// The figure: a group per joint (rest translation = OFFSET), capsules carried by the
// joint at their start, a ball at every joint.
const materials = {};
for (const side of ['left', 'right', 'centre']) {
  const colour = new THREE.Color(meta.colours[side]);
  materials[side] = new THREE.MeshStandardMaterial({ color: colour, roughness: 0.55 });
  materials[side + 'Joint'] = new THREE.MeshStandardMaterial({ color: colour.clone().multiplyScalar(0.7), roughness: 0.5 });
}
const joints = meta.names.map((name, j) => {
  const g = new THREE.Group();
  g.name = name;
  g.position.fromArray(meta.offsets[j]);
  return g;
});
const dancer = new THREE.Group();
scene.add(dancer);
meta.parents.forEach((p, j) => (p >= 0 ? joints[p] : dancer).add(joints[j]));
const up = new THREE.Vector3(0, 1, 0);
for (const [owner, ex, ey, ez, radius, side] of meta.bones) {
  const end = new THREE.Vector3(ex, ey, ez);
  const length = end.length();
  const capsule = new THREE.Mesh(new THREE.CapsuleGeometry(radius, length, 4, 12), materials[side]);
  capsule.position.copy(end).multiplyScalar(0.5);
  capsule.quaternion.setFromUnitVectors(up, end.clone().divideScalar(length));
  capsule.castShadow = true;
  joints[owner].add(capsule);
}
const ball = new THREE.SphereGeometry(1, 16, 12);
meta.jointRadius.forEach((r, j) => {
  if (!(r > 0)) return;
  const m = new THREE.Mesh(ball, materials[meta.jointSides[j] + 'Joint']);
  m.scale.setScalar(r);
  m.castShadow = true;
  joints[j].add(m);
});

// Camera: three-quarter front view, following the dancer's camera target.
const camera = new THREE.PerspectiveCamera(meta.camera.fov, 1, 0.02 * H, 40 * H);
const controls = new OrbitControls(camera, renderer.domElement);
controls.enableDamping = false;
controls.maxPolarAngle = Math.PI * 0.495;  // not under the floor
const lookY = floorY + meta.camera.look * H;
const aim = new THREE.Vector3(target[0], lookY, target[1]);
{
  const [fx, fz] = meta.facing;
  const turn = THREE.MathUtils.degToRad(meta.camera.azimuth), rise = THREE.MathUtils.degToRad(meta.camera.elevation);
  const dx = fx * Math.cos(turn) - fz * Math.sin(turn), dz = fx * Math.sin(turn) + fz * Math.cos(turn);
  const d = meta.cameraDistance;
  camera.position.set(aim.x + d * Math.cos(rise) * dx, lookY + d * Math.sin(rise), aim.z + d * Math.cos(rise) * dz);
  controls.target.copy(aim);
  controls.update();
}
// Sunlight from above, behind the camera and a little to its left (as in dancejax.video):
// shadows fall behind the dancer.
const out = camera.position.clone().sub(aim).setY(0).normalize();
const sunOffset = new THREE.Vector3(out.x + 0.6 * out.z, 2, out.z - 0.6 * out.x).multiplyScalar(1.5 * H);
const followed = new THREE.Vector3(target[0], 0, target[1]);  // the target last applied

let dirty = true;
controls.addEventListener('change', () => { dirty = true; });

function resize() {
  const w = $('stage').clientWidth || window.innerWidth, h = $('stage').clientHeight || window.innerHeight;
  renderer.setSize(w, h, false);
  renderer.domElement.style.width = '100%';
  renderer.domElement.style.height = '100%';
  camera.aspect = w / Math.max(h, 1);
  camera.updateProjectionMatrix();
  dirty = true;
}
window.addEventListener('resize', resize);
resize();

function pose(t) {
  const x = Math.min(Math.max(t * fps, 0), F - 1);
  const f0 = Math.floor(x), f1 = Math.min(f0 + 1, F - 1), u = x - f0;
  const r0 = 3 * f0, r1 = 3 * f1;
  joints[0].position.set(meta.offsets[0][0] + root[r0] + u * (root[r1] - root[r0]),
                         meta.offsets[0][1] + root[r0 + 1] + u * (root[r1 + 1] - root[r0 + 1]),
                         meta.offsets[0][2] + root[r0 + 2] + u * (root[r1 + 2] - root[r0 + 2]));
  const q = [0, 0, 0, 0];
  for (let j = 0; j < J; j++) {
    THREE.Quaternion.slerpFlat(q, 0, quats, 4 * (f0 * J + j), quats, 4 * (f1 * J + j), u);
    joints[j].quaternion.fromArray(q);
  }
  // Move the camera with the target (keeping the viewer's orbit), and the sun with it.
  const tx = target[2 * f0] + u * (target[2 * f1] - target[2 * f0]);
  const tz = target[2 * f0 + 1] + u * (target[2 * f1 + 1] - target[2 * f0 + 1]);
  const shift = new THREE.Vector3(tx - followed.x, 0, tz - followed.z);
  followed.add(shift);
  controls.target.add(shift);
  camera.position.add(shift);
  sun.position.copy(controls.target).add(sunOffset);
  sun.target.position.copy(controls.target);
  return Math.round(x);
}

// ------------------------------------------------------------------------ time and sound

const audio = $('song');
let hasAudio = false;
const audioData = $('dance-audio');
if (audioData && audioData.textContent.trim()) {
  const blob = new Blob([base64Bytes(audioData.textContent)], { type: audioData.dataset.mime });
  audio.src = URL.createObjectURL(blob);
  hasAudio = true;
}
let playing = false, pausedAt = 0, clockBase = 0, clockStart = 0;

function audioDrives() { return hasAudio && !audio.paused && !audio.ended; }
function now() {
  if (!playing) return pausedAt;
  if (audioDrives()) return audio.currentTime;
  return clockBase + (performance.now() - clockStart) / 1000;
}
function startClock(t) { clockBase = t; clockStart = performance.now(); }

const button = $('play'), slider = $('slider'), clock = $('clock'), unmute = $('unmute');
slider.max = String(duration);
const fmt = (t) => `${Math.floor(t / 60)}:${(t % 60).toFixed(1).padStart(4, '0')}`;

async function play() {
  if (pausedAt >= duration - 1e-6) pausedAt = 0;
  playing = true;
  startClock(pausedAt);
  button.textContent = '❚❚';
  button.title = 'pause';
  if (!hasAudio) return;
  audio.currentTime = pausedAt;
  try {
    await audio.play();
  } catch (e) {  // autoplay with sound blocked: muted, with a button to unmute
    if (!playing) return;
    audio.muted = true;
    unmute.hidden = false;
    audio.currentTime = now();
    try { await audio.play(); } catch (e2) { /* the clock drives the dance */ }
  }
}
function pause() {
  pausedAt = Math.min(now(), duration);
  playing = false;
  if (hasAudio) audio.pause();
  button.textContent = '▶';
  button.title = 'play';
  dirty = true;
}
function seek(t) {
  pausedAt = Math.min(Math.max(t, 0), duration);
  if (playing) {
    startClock(pausedAt);
    if (hasAudio) audio.currentTime = pausedAt;
  }
  dirty = true;
}
audio.addEventListener('ended', () => { if (playing) startClock(audio.duration); });
button.addEventListener('click', () => (playing ? pause() : play()));
unmute.addEventListener('click', () => {
  audio.muted = false;
  unmute.hidden = true;
  if (playing && audio.paused) { audio.currentTime = now(); audio.play().catch(() => {}); }
});
let dragging = false;
slider.addEventListener('pointerdown', () => { dragging = true; });
window.addEventListener('pointerup', () => { dragging = false; });
slider.addEventListener('input', () => seek(parseFloat(slider.value)));
window.addEventListener('keydown', (e) => {
  if (e.code === 'Space' && e.target === body) { e.preventDefault(); playing ? pause() : play(); }
});

function fromHash() {
  const m = /(?:^#|&)t=([0-9]*\.?[0-9]+)/.exec(location.hash);
  return m ? parseFloat(m[1]) : null;
}
window.addEventListener('hashchange', () => {
  const t = fromHash();
  if (t !== null) { pause(); seek(t); }
});

function frame() {
  let t = now();
  if (playing && t >= duration) { t = duration; pause(); pausedAt = duration; }
  if (playing || dirty) {
    const f = pose(t);
    renderer.render(scene, camera);
    dirty = false;
    if (!dragging) slider.value = String(t);
    clock.textContent = `${fmt(t)} / ${fmt(duration)}`;
    body.dataset.time = t.toFixed(4);
    body.dataset.frame = String(f);
    body.dataset.state = playing ? 'playing' : 'paused';
    if (!playing) {
      const v = new THREE.Vector3();
      dancer.updateMatrixWorld(true);
      body.dataset.joints = JSON.stringify(joints.map((g) => g.getWorldPosition(v).toArray().map((x) => +x.toFixed(4))));
    }
  }
  requestAnimationFrame(frame);
}

// ------------------------------------------------------------------------ live

let received = 0;
function liveFrame(msg) {
  for (let a = 0; a < 3; a++) root[a] = msg.root[a];
  const toThree = [3, 0, 1, 2];
  for (let j = 0; j < J; j++) {
    for (let i = 0; i < 4; i++) quats[4 * j + toThree[i]] = msg.quats[4 * j + i];
  }
  received += 1;
  clock.textContent = fmt(msg.time);
  body.dataset.time = Number(msg.time).toFixed(4);
  body.dataset.frame = String(msg.frame);
  body.dataset.received = String(received);
  body.dataset.state = 'live';
  dirty = true;
}
function connect() {
  const ws = new WebSocket(`${location.protocol === 'https:' ? 'wss' : 'ws'}://${location.host}${meta.live}`);
  ws.onmessage = (e) => { try { liveFrame(JSON.parse(e.data)); } catch (err) { fail(`a bad frame: ${err}`); } };
  ws.onclose = () => { body.dataset.state = received ? 'waiting' : body.dataset.state; setTimeout(connect, 1000); };
}
function liveLoop() {
  if (dirty) {
    pose(0);
    renderer.render(scene, camera);
    dirty = false;
  }
  requestAnimationFrame(liveLoop);
}

if (meta.live) {
  button.hidden = true;
  slider.hidden = true;
  body.dataset.state = 'waiting';
  body.dataset.received = '0';
  connect();
  liveLoop();
} else {
  const start = fromHash();
  if (start !== null) {
    seek(start);
    pause();
  } else {
    play();
  }
  frame();
}
