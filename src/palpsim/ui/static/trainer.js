// palpsim browser trainer: 3-D view, virtual finger, case editor, live plots.
// The page never steps physics: it sends the finger intent and case edits over the
// WebSocket and draws the snapshots the server pushes (protocol: docs/trainer.md).
// SI on the wire; mm and N/mm only in this view.
import * as THREE from "three";

const MM = 1e3;            // m -> mm for display
const FORCE_ARROW_MM_PER_N = 3.0;
const TRAIL_POINTS = 240;  // about 4 s at 60 Hz
const PLOT_WINDOW_S = 10.0;
const PLOT_FPS = 15;       // plots redraw slower than the 3-D view: they cost CPU, not GPU

const token = new URLSearchParams(location.search).get("token");
const instructor = new URLSearchParams(location.search).get("instructor");
// the exam this page takes: the link's ?exam=KEY, or the key of an exam it started (kept
// for this tab, so that a reload resumes the exam with its markers)
const EXAM_KEY_STORE = "palpsim-exam-key";
function examKey() { return new URLSearchParams(location.search).get("exam") || sessionStorage.getItem(EXAM_KEY_STORE); }
function keepExamKey(key) {
  const u = new URL(location.href);
  if (key) { sessionStorage.setItem(EXAM_KEY_STORE, key); u.searchParams.set("exam", key); }
  else { sessionStorage.removeItem(EXAM_KEY_STORE); u.searchParams.delete("exam"); }
  history.replaceState(null, "", u);
}
const S = window.__palpsim = {
  lastState: null, init: null, case: null, errors: [], notices: [], fps: 0, frames: 0,
  statesReceived: 0, connected: false, ws: null, send: null,
};

// ---------------------------------------------------------------- WebSocket
function connect() {
  const proto = location.protocol === "https:" ? "wss" : "ws";
  const q = new URLSearchParams();
  if (token) q.set("token", token);
  if (instructor) q.set("instructor", instructor);
  if (examKey()) q.set("exam", examKey());
  const ws = new WebSocket(`${proto}://${location.host}/ws` + (q.toString() ? `?${q}` : ""));
  S.ws = ws;
  ws.onopen = () => { S.connected = true; setStatus("connected", true); };
  ws.onclose = () => { S.connected = false; setStatus("disconnected: reconnecting...", false); setTimeout(connect, 1000); };
  ws.onmessage = (ev) => onMessage(JSON.parse(ev.data));
}
function send(obj) {
  if (S.ws && S.ws.readyState === WebSocket.OPEN) S.ws.send(JSON.stringify(obj));
}
S.send = send;

function onMessage(m) {
  switch (m.type) {
    case "state": S.lastState = m; S.lastStateAt = performance.now(); S.statesReceived++; onState(m); break;
    case "init": S.init = m; S.role = m.role; document.body.dataset.role = m.role; setupAxes(m.config.n_axes); setCase(m.case, false, m.case_hidden); fillCaseList(m.cases, m.case_descriptions); showRendering(m.rendering); showNotices(m.notices); showDevice(m.device); showRole(m); showExam(m.exam); showInstructorLink(m.role); rebuildGuide(); break;
    case "assigned": clearError(); showAssigned(m); break;
    case "exam_link_refused": keepExamKey(null); showError(m.message); break;
    case "draft": clearError(); onDraft(m); break;
    case "exam": if (m.mine) clearError(); showExam(m); break;
    case "markers": clearError(); showMarkers(m.markers); break;
    case "exam_result": showResult(m); break;
    case "rendering": showRendering(m); break;
    case "hello": S.clientId = m.client; break;
    case "case": if (m.origin === S.clientId && !m.refused) clearError(); setCase(m.case, m.origin === S.clientId, m.hidden, m.refused); break;
    case "cases": onCases(m); break;
    case "case_exists": onCaseExists(m); break;
    case "case_toml": downloadText("case.toml", m.toml); break;
    case "recording": clearError(); onRecording(m); break;
    case "error": showError(m.message); break;
    default: break;
  }
}

// ---------------------------------------------------------------- 3-D scene (z up, mm)
const canvas = document.getElementById("view");
const renderer = new THREE.WebGLRenderer({ canvas, antialias: false, preserveDrawingBuffer: true });
renderer.setPixelRatio(Math.min(1.5, window.devicePixelRatio || 1));
const scene = new THREE.Scene();
scene.background = new THREE.Color(0x15181c);
const camera = new THREE.PerspectiveCamera(40, 1, 1, 1000);
camera.up.set(0, 0, 1);
let camAz = -Math.PI / 2, camEl = 0.9, camDist = 105;
S.camera = () => ({ az: camAz, el: camEl });  // for tests: the 3-D view's direction
function placeCamera() {
  camera.position.set(camDist * Math.cos(camEl) * Math.cos(camAz),
                      camDist * Math.cos(camEl) * Math.sin(camAz), camDist * Math.sin(camEl));
  camera.lookAt(0, 0, 0);
}
placeCamera();
scene.add(new THREE.HemisphereLight(0xffffff, 0x334455, 1.2));
const sun = new THREE.DirectionalLight(0xffffff, 1.5); sun.position.set(30, -40, 80); scene.add(sun);

const plate = new THREE.Mesh(new THREE.BoxGeometry(50, 50, 2),
  new THREE.MeshStandardMaterial({ color: 0xe8b8a0, roughness: 0.8 }));
plate.position.z = -1.0; scene.add(plate);
const grid = new THREE.GridHelper(50, 10, 0x886655, 0xaa8877);
grid.rotation.x = Math.PI / 2; grid.position.z = 0.02; scene.add(grid);
const axes = new THREE.AxesHelper(8); axes.position.set(-25, -25, 0.05); scene.add(axes);

const lumpGroup = new THREE.Group(); scene.add(lumpGroup);
// the exam's markers (blue rings) and, after "finish", the truth (red rings) with a
// line from each matched marker to its lump; drawn in both views
const overlayGroup = new THREE.Group(); scene.add(overlayGroup);
// the vertical-strip guide (the search pattern the exam scores): strips across the search
// area, one pad radius apart (init.config.strip_guide_step_m), each overlapping the last
const guideGroup = new THREE.Group(); scene.add(guideGroup);
const guideMat = new THREE.LineDashedMaterial({ color: 0x006d2c, dashSize: 1.5, gapSize: 1.5 });
S.guide = { strips: 0 };
function guideStrips() {
  const c = S.init?.config;
  if (!c || !document.getElementById("strip-guide").checked) return [];
  const half = c.search_area_half_m * MM, step = c.strip_guide_step_m * MM, xs = [];
  for (let x = -half; x <= half + 1e-9; x += step) xs.push(x);
  return xs.map((x) => [x, -half, half]);
}
function rebuildGuide() {
  for (const ch of [...guideGroup.children]) { guideGroup.remove(ch); ch.geometry?.dispose(); }
  const strips = guideStrips();
  for (const [x, y0, y1] of strips) {
    const l = new THREE.Line(new THREE.BufferGeometry().setFromPoints(
      [new THREE.Vector3(x, y0, 0.15), new THREE.Vector3(x, y1, 0.15)]), guideMat);
    l.computeLineDistances(); guideGroup.add(l);
  }
  S.guide = { strips: strips.length };
}
document.getElementById("strip-guide").addEventListener("change", rebuildGuide);
const MARKER_DEFAULT_R_MM = 3.0;  // a marker placed without a size
// the graphics drawn on the plate, each at >= 3:1 contrast against it (WCAG 1.4.11;
// tests/ui/test_accessibility.py), and the force map: dark blue (0 N) to dark orange
// (FORCE_COLOR_FULL_N), a blue-orange ramp that colour-blind eyes tell apart, beside
// the force as a number in the readout
const PALETTE = S.palette = {
  plate: "#e8b8a0", trail: "#102a60", intent: "#00441b", marker: "#0033a0", truth: "#a00000",
  pair: "#333333", guide: "#006d2c", arrow: "#7a2e00", forceLow: "#0b3c8c", forceHigh: "#8a3b00",
};
const markerMat = new THREE.MeshBasicMaterial({ color: PALETTE.marker, side: THREE.DoubleSide });
const truthMat = new THREE.MeshBasicMaterial({ color: PALETTE.truth, side: THREE.DoubleSide });
const pairMat = new THREE.LineBasicMaterial({ color: PALETTE.pair });
const lumpMat = new THREE.MeshStandardMaterial({ color: 0xc04050, transparent: true, opacity: 0.55 });
const softMat = new THREE.LineBasicMaterial({ color: 0x60c0ff });

const finger = new THREE.Mesh(new THREE.SphereGeometry(2.0, 24, 16),
  new THREE.MeshBasicMaterial({ color: 0x0b3c8c }));
finger.position.z = 2.0; scene.add(finger);
const intentMark = new THREE.Mesh(new THREE.RingGeometry(1.6, 2.2, 32),
  new THREE.MeshBasicMaterial({ color: 0x00441b, side: THREE.DoubleSide }));
intentMark.position.z = 0.1; scene.add(intentMark);
const arrow = new THREE.ArrowHelper(new THREE.Vector3(1, 0, 0), new THREE.Vector3(), 1, 0x7a2e00, 2.5, 1.5);
arrow.position.z = 2.0; scene.add(arrow);

const trailPos = new Float32Array(TRAIL_POINTS * 3);
const trailCol = new Float32Array(TRAIL_POINTS * 3);
const trailGeo = new THREE.BufferGeometry();
trailGeo.setAttribute("position", new THREE.BufferAttribute(trailPos, 3));
trailGeo.setAttribute("color", new THREE.BufferAttribute(trailCol, 3));
const trail = new THREE.Line(trailGeo, new THREE.LineBasicMaterial({ vertexColors: true }));
scene.add(trail);
let trailN = 0;
const bg = new THREE.Color(0xe8b8a0), fg = new THREE.Color(0x102a60);  // the trail fades into the plate

function pushTrail(x, y) {
  trailPos.copyWithin(3, 0, (TRAIL_POINTS - 1) * 3);
  trailPos[0] = x; trailPos[1] = y; trailPos[2] = 0.3;
  trailN = Math.min(TRAIL_POINTS, trailN + 1);
  const c = new THREE.Color();
  for (let i = 0; i < TRAIL_POINTS; i++) {
    c.copy(fg).lerp(bg, Math.min(1, i / trailN));  // fades with age
    trailCol[3 * i] = c.r; trailCol[3 * i + 1] = c.g; trailCol[3 * i + 2] = c.b;
  }
  trailGeo.setDrawRange(0, trailN);
  trailGeo.attributes.position.needsUpdate = true;
  trailGeo.attributes.color.needsUpdate = true;
}

// what the plate draws: the case in use, or on the instructor's page the draft being
// edited (a private preview: the device renders the case in use until "apply")
function shownCase() { return (S.role === "instructor" && S.dirty && S.draft) ? S.draft : S.case; }
function rebuildLumps() {
  for (const ch of [...lumpGroup.children]) { lumpGroup.remove(ch); ch.geometry?.dispose(); }
  rebuildBed();
  const shown = shownCase();
  if (!shown) return;
  for (const l of shown.lumps || []) {
    if (l.shape === "sphere") {
      const r = l.radius_m * MM;
      const m = new THREE.Mesh(new THREE.SphereGeometry(r, 32, 16), lumpMat);
      m.position.set(l.center_m[0] * MM, l.center_m[1] * MM, 0);
      m.scale.z = 0.35;  // a flattened dome on the plate; the lump is a circle in x-y
      lumpGroup.add(m);
      for (const sr of l.soft_regions || []) {
        const a0 = Math.atan2(sr.axis[1], sr.axis[0]), h = sr.half_angle_rad, pts = [];
        for (let i = 0; i <= 32; i++) {
          const a = a0 - h + (2 * h * i) / 32;
          pts.push(new THREE.Vector3(m.position.x + (r + 0.6) * Math.cos(a), m.position.y + (r + 0.6) * Math.sin(a), 0.4));
        }
        lumpGroup.add(new THREE.Line(new THREE.BufferGeometry().setFromPoints(pts), softMat));
      }
    } else if (l.shape === "capsule") {
      const a = new THREE.Vector3(l.start_m[0] * MM, l.start_m[1] * MM, 0);
      const b = new THREE.Vector3(l.end_m[0] * MM, l.end_m[1] * MM, 0);
      const len = a.distanceTo(b), r = l.radius_m * MM;
      const m = new THREE.Mesh(new THREE.CapsuleGeometry(r, len, 8, 16), lumpMat);
      m.position.copy(a).add(b).multiplyScalar(0.5);
      m.quaternion.setFromUnitVectors(new THREE.Vector3(0, 1, 0), b.clone().sub(a).normalize());
      lumpGroup.add(m);
    }
  }
}
const showLumps = document.getElementById("show-lumps");
// the practice case's lumps, unless hidden, or while an exam's result shows its truth
// (one case on the plate at a time: the truth rings, not the practice lumps beside them)
function updateLumpVisibility() { lumpGroup.visible = showLumps.checked && !(S.exam && S.exam.shownResult); }
showLumps.addEventListener("change", updateLumpVisibility);
S.lumpsShown = () => lumpGroup.visible;  // for tests

function resize() {
  const w = canvas.clientWidth, h = canvas.clientHeight;
  if (canvas.width !== Math.floor(w * renderer.getPixelRatio()) || canvas.height !== Math.floor(h * renderer.getPixelRatio())) {
    renderer.setSize(w, h, false);
    camera.aspect = w / Math.max(1, h); camera.updateProjectionMatrix();
  }
}

// ---------------------------------------------------------------- force by colour
// the finger is coloured by the force it feels: dark blue at 0 N to dark orange at FORCE_COLOR_FULL_N (PALETTE)
const FORCE_COLOR_FULL_N = 5.0;
const fingerColor = new THREE.Color();
const rgbOf = (hex) => [1, 3, 5].map((i) => parseInt(hex.slice(i, i + 2), 16) / 255);
const FORCE_LOW_RGB = rgbOf(PALETTE.forceLow), FORCE_HIGH_RGB = rgbOf(PALETTE.forceHigh);
function forceColor(fm) {  // straight between the two stops in sRGB
  const t = Math.min(1, Math.max(0, fm / FORCE_COLOR_FULL_N));
  const [r, g, b] = FORCE_LOW_RGB.map((lo, i) => lo + t * (FORCE_HIGH_RGB[i] - lo));
  return fingerColor.setRGB(r, g, b, THREE.SRGBColorSpace);
}

// ---------------------------------------------------------------- 2-D top view
// Chosen by the "view" control, or automatically when the 3-D view stays below
// AUTO_2D_BELOW_FPS for AUTO_2D_AFTER_S seconds (software WebGL on a busy machine): a
// plain canvas drawing of the plate, lumps, trail, intent, finger and force, no WebGL.
const AUTO_2D_BELOW_FPS = 20, AUTO_2D_AFTER_S = 3;
const view2d = document.getElementById("view2d"), ctx2d = view2d.getContext("2d");
const viewModeEl = document.getElementById("view-mode"), viewNote = document.getElementById("view-note");
S.view = "3d";
let slowSeconds = 0;
function setView(v, why) {
  S.view = v;
  canvas.hidden = v !== "3d"; view2d.hidden = v !== "2d";
  viewNote.textContent = why || "";
}
viewModeEl.addEventListener("change", () => {
  slowSeconds = 0;
  setView(viewModeEl.value === "2d" ? "2d" : "3d", "");
});
// ?view=auto|3d|2d chooses the view at load (default auto)
const viewParam = new URLSearchParams(location.search).get("view");
if (["auto", "3d", "2d"].includes(viewParam)) viewModeEl.value = viewParam;
setView(viewModeEl.value === "2d" ? "2d" : "3d", "");
function watchSpeed() {  // once a second, with the measured fps
  if (viewModeEl.value !== "auto" || S.view !== "3d") return;
  slowSeconds = S.fps < AUTO_2D_BELOW_FPS ? slowSeconds + 1 : 0;
  if (slowSeconds >= AUTO_2D_AFTER_S)
    setView("2d", `2-D top view: the 3-D view ran at ${S.fps.toFixed(0)} fps (below ${AUTO_2D_BELOW_FPS})`);
}
const PLATE_HALF_MM = 25;
const hud = document.getElementById("hud");
function map2d() {  // mm -> css px of the 2-D canvas, y up; the plate below the HUD panel
  const w = view2d.clientWidth, h = view2d.clientHeight;
  const vb = view2d.getBoundingClientRect(), hb = hud.getBoundingClientRect();
  const overlaps = hb.bottom > vb.top && hb.top < vb.bottom && hb.right > vb.left && hb.left < vb.right;
  const top = overlaps ? Math.min(h * 0.5, hb.bottom - vb.top + 6) : 0;  // (a phone: the HUD is above)
  const k = (0.94 * Math.min(w, h - top)) / (2 * PLATE_HALF_MM);
  return { k, cx: w / 2, cy: top + (h - top) / 2, w, h };
}
function draw2d(st) {
  const dpr = Math.min(1.5, window.devicePixelRatio || 1), m = map2d(), c = ctx2d;
  if (view2d.width !== Math.floor(m.w * dpr) || view2d.height !== Math.floor(m.h * dpr)) {
    view2d.width = Math.floor(m.w * dpr); view2d.height = Math.floor(m.h * dpr);
  }
  const X = (x) => m.cx + x * m.k, Y = (y) => m.cy - y * m.k;
  c.setTransform(dpr, 0, 0, dpr, 0, 0);
  c.fillStyle = "#15181c"; c.fillRect(0, 0, m.w, m.h);
  c.fillStyle = "#e8b8a0"; c.fillRect(X(-PLATE_HALF_MM), Y(PLATE_HALF_MM), 2 * PLATE_HALF_MM * m.k, 2 * PLATE_HALF_MM * m.k);
  c.strokeStyle = "#aa8877"; c.lineWidth = 1; c.beginPath();
  for (let g = -PLATE_HALF_MM; g <= PLATE_HALF_MM; g += 5) {
    c.moveTo(X(g), Y(-PLATE_HALF_MM)); c.lineTo(X(g), Y(PLATE_HALF_MM));
    c.moveTo(X(-PLATE_HALF_MM), Y(g)); c.lineTo(X(PLATE_HALF_MM), Y(g));
  }
  c.stroke();
  if (lumpGroup.visible && shownCase()) {
    c.fillStyle = "rgba(192, 64, 80, 0.55)"; c.strokeStyle = "rgba(192, 64, 80, 0.55)";
    for (const l of shownCase().lumps || []) {
      if (l.shape === "sphere") {
        c.beginPath(); c.arc(X(l.center_m[0] * MM), Y(l.center_m[1] * MM), l.radius_m * MM * m.k, 0, 2 * Math.PI); c.fill();
      } else if (l.shape === "capsule") {
        c.lineCap = "round"; c.lineWidth = 2 * l.radius_m * MM * m.k; c.beginPath();
        c.moveTo(X(l.start_m[0] * MM), Y(l.start_m[1] * MM)); c.lineTo(X(l.end_m[0] * MM), Y(l.end_m[1] * MM)); c.stroke();
      }
    }
  }
  const bed = shownCase()?.bed;
  if (lumpGroup.visible && bed) {  // 3 axes: the inclusions seen from above
    c.fillStyle = "rgba(144, 32, 32, 0.5)";
    for (const inc of bed.inclusions || []) {
      c.beginPath();
      c.ellipse(X(inc.center_m[0] * MM), Y(inc.center_m[1] * MM), inc.semi_axes_m[0] * MM * m.k,
                inc.semi_axes_m[1] * MM * m.k, 0, 0, 2 * Math.PI);
      c.fill();
    }
  }
  if (trailN > 1) {
    c.strokeStyle = PALETTE.trail; c.lineWidth = 1.5; c.beginPath();
    c.moveTo(X(trailPos[0]), Y(trailPos[1]));
    for (let i = 1; i < trailN; i++) c.lineTo(X(trailPos[3 * i]), Y(trailPos[3 * i + 1]));
    c.stroke();
  }
  const strips = guideStrips();
  if (strips.length) {
    c.strokeStyle = PALETTE.guide; c.lineWidth = 1; c.setLineDash([4, 4]); c.beginPath();
    for (const [x, y0, y1] of strips) { c.moveTo(X(x), Y(y0)); c.lineTo(X(x), Y(y1)); }
    c.stroke(); c.setLineDash([]);
  }
  drawOverlay2d(c, X, Y, m.k);
  if (!st || !st.position_m) return;
  const x = st.position_m[0] * MM, y = st.position_m[1] * MM;
  c.fillStyle = `#${fingerColor.getHexString()}`; c.beginPath(); c.arc(X(x), Y(y), FINGER_R_MM * m.k, 0, 2 * Math.PI); c.fill();
  c.strokeStyle = PALETTE.intent; c.lineWidth = 2; c.beginPath();  // the intent, over the finger
  c.arc(X(st.intent_position_m[0] * MM), Y(st.intent_position_m[1] * MM), 2.6 * m.k, 0, 2 * Math.PI); c.stroke();
  const f = st.force_n || [0, 0], fm = Math.hypot(f[0] || 0, f[1] || 0);
  if (fm > 0.05) {
    const len = Math.max(3, fm * FORCE_ARROW_MM_PER_N), ux = f[0] / fm, uy = f[1] / fm;
    const ex = x + ux * len, ey = y + uy * len;
    c.strokeStyle = PALETTE.arrow; c.lineWidth = 2; c.beginPath(); c.moveTo(X(x), Y(y)); c.lineTo(X(ex), Y(ey));
    c.lineTo(X(ex - 2.5 * ux + 1.2 * uy), Y(ey - 2.5 * uy - 1.2 * ux)); c.moveTo(X(ex), Y(ey));
    c.lineTo(X(ex - 2.5 * ux - 1.2 * uy), Y(ey - 2.5 * uy + 1.2 * ux)); c.stroke();
  }
}

let fpsFrames = 0, fpsT0 = performance.now(), lastPlotT = 0;
function frame(now) {
  const st = S.lastState;
  if (st && st.force_n) {
    const f = st.force_n;
    S.fingerForceN = Math.hypot(f[0] || 0, f[1] || 0, S.nAxes === 3 ? f[2] || 0 : 0);
    S.fingerColor = `#${forceColor(S.fingerForceN).getHexString()}`;
    finger.material.color.copy(fingerColor);
  }
  if (S.view === "2d") draw2d(st);
  else draw3d(st);
  if (echoSeen !== null) { pushSample(S.latency.drawnMs, performance.now() - echoSeen); echoSeen = null; }
  S.frames++; fpsFrames++;
  if (now - fpsT0 >= 1000) {
    S.fps = (fpsFrames * 1000) / (now - fpsT0); fpsFrames = 0; fpsT0 = now;
    send({ type: "client_stats", fps: Math.round(S.fps * 10) / 10 });
    showRates(); watchSpeed();
  }
  if (now - lastPlotT >= 1000 / PLOT_FPS) { drawPlots(); lastPlotT = now; }
  requestAnimationFrame(frame);
}
function draw3d(st) {
  resize();
  if (st && st.position_m) {
    const x = st.position_m[0] * MM, y = st.position_m[1] * MM;
    finger.position.x = x; finger.position.y = y;
    if (S.nAxes === 3) {  // the fingertip (sphere bottom) at the platform's z
      finger.position.z = st.position_m[2] * MM + FINGER_R_MM;
      arrow.position.z = finger.position.z;
      cutPlane.constant = -y; S.cut.y_mm = y;
      if (S.cut.enabled) placeCaps(y);
    }
    intentMark.position.x = st.intent_position_m[0] * MM; intentMark.position.y = st.intent_position_m[1] * MM;
    const f = st.force_n || [0, 0], fx = f[0] || 0, fy = f[1] || 0, fm = Math.hypot(fx, fy);
    arrow.visible = fm > 0.05;
    if (arrow.visible) {
      arrow.position.set(x, y, finger.position.z);
      arrow.setDirection(new THREE.Vector3(fx / fm, fy / fm, 0));
      arrow.setLength(Math.max(3, fm * FORCE_ARROW_MM_PER_N), 2.5, 1.5);
    }
  }
  renderer.render(scene, camera);
}
requestAnimationFrame(frame);

// ---------------------------------------------------------------- virtual finger
const ray = new THREE.Raycaster(), ndc = new THREE.Vector2();
const platePlane = new THREE.Plane(new THREE.Vector3(0, 0, 1), 0);
let dragging = false, rotating = null, pendingFinger = null;
const pressEl = document.getElementById("press"), pressVal = document.getElementById("press-val");
function pressForce() { return parseFloat(pressEl.value); }
function setPress(v) {
  pressEl.value = Math.max(0, Math.min(5, v)).toFixed(1);
  pressVal.textContent = `${pressForce().toFixed(1)} N`;
  const cur = fingerTarget(); if (cur) setFinger(cur);
}
pressEl.addEventListener("input", () => setPress(pressForce()));

function planePoint(ev) {
  if (S.view === "2d") {
    const r = view2d.getBoundingClientRect(), m = map2d();
    return { x: (ev.clientX - r.left - m.cx) / m.k, y: (m.cy - (ev.clientY - r.top)) / m.k };
  }
  const r = canvas.getBoundingClientRect();
  ndc.set(((ev.clientX - r.left) / r.width) * 2 - 1, -((ev.clientY - r.top) / r.height) * 2 + 1);
  ray.setFromCamera(ndc, camera);
  const p = new THREE.Vector3();
  return ray.ray.intersectPlane(platePlane, p) ? p : null;
}
// exposed for tests and scripting: world point (mm) -> client pixel
S.projectMm = (xMm, yMm) => {
  if (S.view === "2d") {
    const r = view2d.getBoundingClientRect(), m = map2d();
    return [r.left + m.cx + xMm * m.k, r.top + m.cy - yMm * m.k];
  }
  const v = new THREE.Vector3(xMm, yMm, 0).project(camera), r = canvas.getBoundingClientRect();
  return [r.left + ((v.x + 1) / 2) * r.width, r.top + ((1 - v.y) / 2) * r.height];
};
function fingerTo(ev) {
  const p = planePoint(ev);
  if (!p) return;
  const lim = (S.init?.config?.finger_limit_m ?? 0.021) * MM;
  setFinger([Math.max(-lim, Math.min(lim, p.x)) / MM, Math.max(-lim, Math.min(lim, p.y)) / MM],
            ev.timeStamp);
}
for (const el of [canvas, view2d]) bindPointer(el);
function bindPointer(el) {
el.addEventListener("contextmenu", (ev) => ev.preventDefault());
el.addEventListener("pointerdown", (ev) => {
  el.setPointerCapture(ev.pointerId);
  if (ev.button === 2) { if (el === canvas) rotating = { x: ev.clientX, y: ev.clientY }; return; }
  dragging = true; fingerTo(ev);
});
el.addEventListener("pointermove", (ev) => {
  if (rotating) {
    camAz -= (ev.clientX - rotating.x) * 0.01;
    camEl = Math.max(0.15, Math.min(1.5, camEl + (ev.clientY - rotating.y) * 0.01));
    rotating = { x: ev.clientX, y: ev.clientY }; placeCamera(); return;
  }
  if (dragging) fingerTo(ev);
});
el.addEventListener("pointerup", () => { dragging = false; rotating = null; });
el.addEventListener("pointercancel", () => { dragging = false; rotating = null; });
el.addEventListener("wheel", (ev) => {
  ev.preventDefault();
  if (S.nAxes === 3 && ev.shiftKey) setDepth(pressDepthMm() + Math.sign(ev.deltaY) * 0.5);
  else setPress(pressForce() - Math.sign(ev.deltaY) * 0.25);
}, { passive: false });
}
// Finger messages leave from the input event itself, not from the drawing: a slow frame
// cannot hold them back. At most one per FINGER_MIN_INTERVAL_MS (the server rate-limits
// floods); a move inside that interval is sent when it ends (the latest position wins).
const FINGER_MIN_INTERVAL_MS = 16;
const LATENCY_SAMPLES = 500;
S.latency = { sendMs: [], drawnMs: [] };  // input event -> message sent / intent drawn
let lastFingerSendT = -1e9, lastSentFinger = null, fingerTimer = null, pendingEvT = null, echoWanted = null, echoSeen = null;
// where this page last asked the finger to go: the pending move, else the last one sent
// within a second (the server's echo may not be back: key presses in quick succession add
// up, a wheel tick during a drag keeps the drag's position), else the server's intent
function fingerTarget() {
  if (pendingFinger) return pendingFinger.slice();
  if (lastSentFinger && performance.now() - lastFingerSendT < 1000) return lastSentFinger.slice();
  return S.lastState ? S.lastState.intent_position_m.slice() : null;
}
function pushSample(list, v) { list.push(v); if (list.length > LATENCY_SAMPLES) list.shift(); }
function setFinger(pos, evT) {
  pendingFinger = pos;
  if (evT !== undefined && pendingEvT === null) pendingEvT = evT;
  flushFinger();
}
function flushFinger() {
  if (!pendingFinger) return;
  const now = performance.now(), wait = lastFingerSendT + FINGER_MIN_INTERVAL_MS - now;
  if (wait > 0) {
    if (!fingerTimer) fingerTimer = setTimeout(() => { fingerTimer = null; flushFinger(); }, wait);
    return;
  }
  const msg = { type: "finger", position_m: pendingFinger, press_force_n: pressForce() };
  if (S.nAxes === 3) msg.press_depth_m = pressDepthMm() / MM;
  send(msg); lastFingerSendT = now; lastSentFinger = pendingFinger.slice();
  if (pendingEvT !== null) {  // the oldest input event this message answers
    pushSample(S.latency.sendMs, now - pendingEvT);
    echoWanted = { pos: pendingFinger.slice(), t: pendingEvT };
    pendingEvT = null;
  }
  pendingFinger = null;
}
// the intent the server echoes in its state is drawn by the next frame
function noteEcho(st) {
  if (!echoWanted || !st.intent_position_m) return;
  const d = Math.hypot(st.intent_position_m[0] - echoWanted.pos[0], st.intent_position_m[1] - echoWanted.pos[1]);
  if (d < 1e-7) { echoSeen = echoWanted.t; echoWanted = null; }
}

// ---------------------------------------------------------------- state, readouts
let lastTrailT = -1;
function onState(st) {
  noteEcho(st);
  if (st.exam && (st.exam.paused || null) !== (S.examPaused || null)) {  // a fault under the exam
    S.examPaused = st.exam.paused || null;
    document.getElementById("exam-notice").textContent = S.examPaused ? `exam paused: ${S.examPaused}; restarting the loop ends it as abandoned` : "";
  }
  if (st.withheld) {  // another page's exam: its finger is not shown here
    document.getElementById("readout").textContent = st.withheld;
  } else {
    if (st.time_s !== lastTrailT && st.position_m) { pushTrail(st.position_m[0] * MM, st.position_m[1] * MM); lastTrailT = st.time_s; }
    plotPush(st);
    const f = st.force_n || [0, 0];
    document.getElementById("readout").textContent =
      `finger ${(st.position_m[0] * MM).toFixed(1)}, ${(st.position_m[1] * MM).toFixed(1)} mm  |F| ${Math.hypot(f[0] || 0, f[1] || 0).toFixed(2)} N`;
    if (S.nAxes === 3) showDepth(st);
  }
  const banner = document.getElementById("banner");
  banner.hidden = !st.faulted;  // the fault banner carries its own restart button
  if (st.faulted) document.getElementById("banner-text").textContent = `loop stopped in the safe state: ${st.fault || "fault"}`;
  if (st.exam && st.exam.active) {
    const t = Math.floor(st.exam.elapsed_s);
    document.getElementById("exam-timer").textContent = `${Math.floor(t / 60)}:${String(t % 60).padStart(2, "0")}`;
  }
  const rec = document.getElementById("record");
  rec.classList.toggle("on", !!st.recording);
  rec.textContent = st.recording ? "stop recording" : "start recording";
}
function showRates() {
  const st = S.connected ? S.lastState : null;  // no stale loop rate while disconnected
  document.getElementById("rates").textContent =
    `view ${S.fps.toFixed(0)} fps | loop ${st ? st.loop_rate_hz.toFixed(0) : "-"} Hz | tabs ${st ? st.clients : "-"}`;
}
function setStatus(text, ok) { const el = document.getElementById("status"); el.textContent = text; el.classList.toggle("ok", ok); }
// the state stream stopped (a stalled server, a cut network): say so within a second
// (0.8 s without a state, checked every 0.1 s; staleShownAfterS: how long it took)
S.lastStateAt = null; S.stale = false; S.staleShownAfterS = null;
setInterval(() => {
  if (!S.connected || S.lastStateAt === null) return;
  const quiet = (performance.now() - S.lastStateAt) / 1000;
  if (quiet >= 0.8) {
    if (!S.stale) S.staleShownAfterS = quiet;
    S.stale = true; setStatus(`no updates for ${quiet.toFixed(1)} s`, false);
  } else if (S.stale) { S.stale = false; setStatus("connected", true); }
}, 100);
// a refusal where the eye is: in the banner at the top, and beside the control that
// caused it (the last one used); the next success clears both
S.lastControl = null;
document.addEventListener("click", (ev) => { const c = ev.target.closest("button, select, input, label.button"); if (c) S.lastControl = c; }, true);
document.addEventListener("change", (ev) => { const c = ev.target.closest("select, input"); if (c) S.lastControl = c; }, true);
function showError(msg) {
  S.errors.push(msg);
  const el = document.getElementById("errors");
  el.textContent = msg; el.dataset.count = S.errors.length;
  // plain words first; the technical reason ("Why: ...") one click away
  const [plainText, why] = msg.split(" Why: "), alertText = document.getElementById("alert-text");
  alertText.textContent = plainText;
  if (why) {
    const d = document.createElement("details"), sm = document.createElement("summary");
    sm.textContent = "why"; d.appendChild(sm); d.appendChild(document.createTextNode(why)); alertText.appendChild(d);
  }
  document.getElementById("alert").hidden = false;
  for (const old of document.querySelectorAll(".refusal")) old.remove();
  const c = S.lastControl;
  if (c && c.isConnected && !c.closest("#alert")) {
    const note = document.createElement("span"); note.className = "refusal"; note.setAttribute("role", "status");
    note.textContent = plainText; c.insertAdjacentElement("afterend", note);
  }
}
function clearError() {
  document.getElementById("errors").textContent = ""; document.getElementById("alert").hidden = true;
  for (const old of document.querySelectorAll(".refusal")) old.remove();
}
document.getElementById("alert-close").onclick = () => clearError();
// a note about the case (saved, fixed by an exam) shows beside the case controls
function note(msg) { document.getElementById("errors").textContent = ""; document.getElementById("case-info").textContent = msg; }

// ---------------------------------------------------------------- 3 axes: pressing, tissue with depth, cut view
const FINGER_R_MM = 2.0;
const LAYER_COLORS = { skin: 0xe8b8a0, fat: 0xf0d060, glandular: 0xe07890 };
const INCLUSION_COLORS = { carcinoma: 0x902020, carcinoma_high_grade: 0x600000, fibroadenoma: 0x4060c0 };
// the cut removes the tissue between the viewer (at -y) and the finger: its face, at the
// finger's y, faces the camera
const cutPlane = new THREE.Plane(new THREE.Vector3(0, 1, 0), 0);
renderer.localClippingEnabled = true;
const bedGroup = new THREE.Group(); scene.add(bedGroup);
S.nAxes = 2; S.cut = { enabled: false, y_mm: 0 };
const depthEl = document.getElementById("press-depth"), depthVal = document.getElementById("press-depth-val");
function pressDepthMm() { return parseFloat(depthEl.value); }
function setDepth(v) {
  depthEl.value = Math.max(0, Math.min(20, v)).toFixed(1);
  depthVal.textContent = `${pressDepthMm().toFixed(1)} mm`;
  const cur = fingerTarget(); if (cur) setFinger(cur);
}
depthEl.addEventListener("input", () => setDepth(pressDepthMm()));
function setupAxes(n) {
  S.nAxes = n;
  document.getElementById("depth-controls").hidden = n !== 3;
  plate.visible = n !== 3;
}
const KEY_STEP_MM = 1.0;  // one arrow key press moves the finger's intent this far
// the keys drive the finger and the view only from the view (or with nothing focused):
// a focused button, field or list keeps its own keys
function keysForView(ev) {
  const t = ev.target;
  return t === document.body || t === document.documentElement || t.id === "view" || t.id === "view2d";
}
document.addEventListener("keydown", (ev) => {  // q / e turn the 3-D view, r / f tilt it
  if (!keysForView(ev)) return;
  const turn = { q: [0.1, 0], e: [-0.1, 0], r: [0, 0.1], f: [0, -0.1] }[ev.key];
  if (!turn) return;
  camAz += turn[0]; camEl = Math.max(0.15, Math.min(1.5, camEl + turn[1])); placeCamera(); ev.preventDefault();
});
document.addEventListener("keydown", (ev) => {
  if (!keysForView(ev) || !S.lastState) return;
  const dirs = { ArrowLeft: [-1, 0], ArrowRight: [1, 0] };
  if (S.nAxes !== 3) { dirs.ArrowUp = [0, 1]; dirs.ArrowDown = [0, -1]; }
  const d = dirs[ev.key];
  if (!d) return;
  const lim = (S.init?.config?.finger_limit_m ?? 0.021);
  const cur = fingerTarget();
  const step = (ev.shiftKey ? 5 : 1) * KEY_STEP_MM / MM;
  setFinger([Math.max(-lim, Math.min(lim, cur[0] + d[0] * step)),
             Math.max(-lim, Math.min(lim, cur[1] + d[1] * step))], ev.timeStamp);
  ev.preventDefault();
});
document.addEventListener("keydown", (ev) => {
  if (S.nAxes !== 3 || !keysForView(ev)) return;
  if (ev.key === "ArrowDown") { setDepth(pressDepthMm() + 0.5); ev.preventDefault(); }
  if (ev.key === "ArrowUp") { setDepth(pressDepthMm() - 0.5); ev.preventDefault(); }
});
const cutEl = document.getElementById("cut-view");
cutEl.addEventListener("change", () => { S.cut.enabled = cutEl.checked; rebuildBed(); });
function bedMaterial(color, cut, opacity) {
  // cut view: flat, opaque colours, both faces drawn (a clipped box shows its inside as
  // the cut face: a diagram of the section); otherwise the tissue is a faint
  // skin-coloured volume and the inclusions show through it
  // (front faces only: the section caps close the cut, and software WebGL draws half)
  if (cut) return new THREE.MeshBasicMaterial({ color, side: THREE.FrontSide, clippingPlanes: [cutPlane] });
  return new THREE.MeshStandardMaterial({ color, roughness: 0.9, side: THREE.DoubleSide,
    transparent: true, opacity, depthWrite: false });
}
// the section at the cut: one flat rectangle per layer and an ellipse per inclusion, in
// the plane y = finger y, facing the viewer (clipped boxes are hollow, so the faces of
// the section are drawn explicitly; placeCaps moves them with the finger every frame)
const caps = [];
function placeCaps(yMm) {
  for (const c of caps) {
    if (c.inclusion) {
      const inc = c.inclusion, q = 1 - ((yMm - inc.center_m[1] * MM) / (inc.semi_axes_m[1] * MM)) ** 2;
      c.mesh.visible = q > 0;
      if (q > 0) c.mesh.scale.set(inc.semi_axes_m[0] * MM * Math.sqrt(q), inc.semi_axes_m[2] * MM * Math.sqrt(q), 1);
      c.mesh.position.y = yMm - 0.05;  // in front of the layers' faces
    } else {
      c.mesh.position.y = yMm;
    }
  }
}
function rebuildBed() {
  for (const ch of [...bedGroup.children]) { bedGroup.remove(ch); ch.geometry?.dispose(); ch.material?.dispose(); }
  caps.length = 0;
  const bed = shownCase()?.bed;
  S.cut.layers = 0;
  if (!bed || S.nAxes !== 3) return;
  const cut = S.cut.enabled, top = (bed.surface_z_m || 0) * MM;
  const facing = new THREE.Quaternion().setFromUnitVectors(new THREE.Vector3(0, 0, 1), new THREE.Vector3(0, -1, 0));
  let z = top;
  for (const l of bed.layers) {
    const t = l.thickness_m * MM, color = LAYER_COLORS[l.material] ?? 0xb0a090;
    const m = new THREE.Mesh(new THREE.BoxGeometry(50, 50, t), bedMaterial(cut ? color : 0xe8b8a0, cut, 0.12));
    m.position.z = z - t / 2; m.name = `layer:${l.name || l.material}`;
    bedGroup.add(m);
    if (cut) {
      const cap = new THREE.Mesh(new THREE.PlaneGeometry(50, t), new THREE.MeshBasicMaterial({ color, side: THREE.DoubleSide }));
      cap.quaternion.copy(facing); cap.position.z = z - t / 2; cap.name = `section:${l.name || l.material}`;
      bedGroup.add(cap); caps.push({ mesh: cap });
    }
    z -= t; S.cut.layers++;
  }
  for (const inc of bed.inclusions || []) {
    const color = INCLUSION_COLORS[inc.material] ?? 0xa03030;
    const m = new THREE.Mesh(new THREE.SphereGeometry(1, 32, 16), bedMaterial(color, cut, 0.8));
    m.scale.set(inc.semi_axes_m[0] * MM, inc.semi_axes_m[1] * MM, inc.semi_axes_m[2] * MM);
    m.position.set(inc.center_m[0] * MM, inc.center_m[1] * MM, inc.center_m[2] * MM);
    m.visible = cut || showLumps.checked; m.name = `inclusion:${inc.name || inc.material}`;
    bedGroup.add(m);
    if (cut) {
      const cap = new THREE.Mesh(new THREE.CircleGeometry(1, 48), new THREE.MeshBasicMaterial({ color, side: THREE.DoubleSide }));
      cap.quaternion.copy(facing); cap.position.set(inc.center_m[0] * MM, 0, inc.center_m[2] * MM);
      cap.name = `section:${inc.name || inc.material}`;
      bedGroup.add(cap); caps.push({ mesh: cap, inclusion: inc });
    }
  }
  if (cut) placeCaps(S.cut.y_mm);
  cutLegend(bed, cut);
}
// the cut view's legend: each layer's colour and its depth below the skin (mm), and the
// inclusions' depth, so the section reads as a diagram with a scale
function cutLegend(bed, cut) {
  const el = document.getElementById("cut-legend"); el.textContent = ""; el.hidden = !cut;
  if (!cut) return;
  const hex = (c) => `#${c.toString(16).padStart(6, "0")}`;
  let depth = 0;
  for (const l of bed.layers) {
    const t = l.thickness_m * MM, sw = document.createElement("span");
    sw.className = "swatch"; sw.style.background = hex(LAYER_COLORS[l.material] ?? 0xb0a090);
    el.appendChild(sw);
    el.appendChild(document.createTextNode(` ${l.name || l.material} ${depth.toFixed(0)}-${(depth + t).toFixed(0)} mm `));
    depth += t;
  }
  const top = (bed.surface_z_m || 0) * MM;
  for (const inc of bed.inclusions || []) {
    const sw = document.createElement("span"); sw.className = "swatch";
    sw.style.background = hex(INCLUSION_COLORS[inc.material] ?? 0xa03030); el.appendChild(sw);
    const d = top - inc.center_m[2] * MM;
    el.appendChild(document.createTextNode(` ${inc.name || inc.material} centre ${d.toFixed(0)} mm deep `));
  }
  el.dataset.layers = String(bed.layers.length);
}
showLumps.addEventListener("change", () => rebuildBed());
function showDepth(st) {
  const lv = document.getElementById("level");
  lv.textContent = `level: ${st.pressure_level}  indentation ${(st.indentation_m * MM).toFixed(1)} mm  tissue ${((st.reference_force_n || [])[2] || 0).toFixed(2)} N`;
  lv.dataset.level = st.pressure_level;
}
function renderBedEditor() {
  const box = document.getElementById("bed"); box.textContent = "";
  const bed = S.draft?.bed;
  if (!bed) return;
  const B = () => S.draft.bed;  // edits go to the draft; "apply" sends it whole
  const mats = S.init?.materials || Object.keys(LAYER_COLORS);
  const pick = (value, onChange, cls) => {
    const sel = document.createElement("select"); if (cls) sel.className = cls;
    for (const n of mats) { const o = document.createElement("option"); o.value = o.textContent = n; sel.appendChild(o); }
    sel.value = value; sel.addEventListener("change", () => { onChange(sel.value); markDirty(); });
    return sel;
  };
  const h = document.createElement("div"); h.className = "note";
  h.textContent = `Tissue with depth (top first, the chest wall below): ${bed.layers.length} layers, ${(bed.inclusions || []).length} inclusions`;
  box.appendChild(h);
  bed.layers.forEach((l, k) => {
    const d = document.createElement("div"); d.className = "layer"; d.dataset.index = k;
    d.appendChild(document.createTextNode(`${l.name || "layer " + k} `));
    d.appendChild(num("mm", (l.thickness_m * MM).toFixed(1), 0.5, (v) => { B().layers[k].thickness_m = v / MM; }, "thickness"));
    if (l.material) d.appendChild(pick(l.material, (v) => { B().layers[k].material = v; }, "material"));
    box.appendChild(d);
  });
  (bed.inclusions || []).forEach((inc, k) => {
    const I = () => B().inclusions[k];
    const d = document.createElement("div"); d.className = "inclusion"; d.dataset.index = k;
    d.appendChild(document.createTextNode(`inclusion ${inc.name || k} `));
    d.appendChild(num("x mm", (inc.center_m[0] * MM).toFixed(1), 0.5, (v) => { I().center_m[0] = v / MM; }, "cx"));
    d.appendChild(num("y mm", (inc.center_m[1] * MM).toFixed(1), 0.5, (v) => { I().center_m[1] = v / MM; }, "cy"));
    d.appendChild(num("depth mm", (-(inc.center_m[2] - (bed.surface_z_m || 0)) * MM).toFixed(1), 0.5,
      (v) => { I().center_m[2] = (B().surface_z_m || 0) - v / MM; }, "depth"));
    d.appendChild(num("diameter mm", (2 * inc.semi_axes_m[0] * MM).toFixed(1), 0.5,
      (v) => { const r = v / (2 * MM); I().semi_axes_m = [r, r, r]; }, "diameter"));
    if (inc.material) d.appendChild(pick(inc.material, (v) => { I().material = v; }, "material"));
    box.appendChild(d);
  });
}

// ---------------------------------------------------------------- live plots (canvas 2-D)
const hist = [];  // {t, fx, fy, rx, ry, x, y, ix, iy}
function plotPush(st) {
  const f = st.force_n || [0, 0], r = st.reference_force_n || [0, 0];
  hist.push({ t: st.time_s, fx: f[0], fy: f[1], rx: r[0], ry: r[1], x: st.position_m[0] * MM, y: st.position_m[1] * MM,
              ix: st.intent_position_m[0] * MM, iy: st.intent_position_m[1] * MM });
  while (hist.length && hist[hist.length - 1].t - hist[0].t > PLOT_WINDOW_S) hist.shift();
  if (hist.length > 1 && hist[hist.length - 1].t < hist[hist.length - 2].t) hist.splice(0, hist.length - 1);  // loop restarted
}
function plot(canvasId, series, unit, minRange) {
  const c = document.getElementById(canvasId), g = c.getContext("2d"), W = c.width, H = c.height;
  g.fillStyle = "#0e1013"; g.fillRect(0, 0, W, H);
  if (hist.length < 2) return;
  const t1 = hist[hist.length - 1].t, t0 = t1 - PLOT_WINDOW_S;
  let lo = Infinity, hi = -Infinity;
  for (const p of hist) for (const s of series) { const v = p[s.key]; if (v != null) { lo = Math.min(lo, v); hi = Math.max(hi, v); } }
  const mid = (lo + hi) / 2, half = Math.max(minRange, (hi - lo) / 2) * 1.1;
  lo = mid - half; hi = mid + half;
  const X = (t) => ((t - t0) / PLOT_WINDOW_S) * (W - 40) + 36, Y = (v) => H - 14 - ((v - lo) / (hi - lo)) * (H - 24);
  g.strokeStyle = "#333"; g.beginPath(); g.moveTo(36, Y(0)); g.lineTo(W, Y(0)); g.stroke();
  g.fillStyle = "#889"; g.font = "10px sans-serif";
  g.fillText(`${hi.toFixed(1)} ${unit}`, 2, 10); g.fillText(`${lo.toFixed(1)}`, 2, H - 14); g.fillText(`t = ${t1.toFixed(1)} s`, W - 70, H - 2);
  let lx = 40;
  for (const s of series) {
    g.strokeStyle = s.color; g.setLineDash(s.dash || []); g.beginPath();
    let first = true;
    for (const p of hist) { const v = p[s.key]; if (v == null) continue; if (first) { g.moveTo(X(p.t), Y(v)); first = false; } else g.lineTo(X(p.t), Y(v)); }
    g.stroke(); g.setLineDash([]);
    g.fillStyle = s.color; g.fillText(s.label, lx, 10); lx += 62;
  }
}
function drawPlots() {
  plot("plot-force", [
    { key: "fx", label: "fg x", color: "#f66" }, { key: "fy", label: "fg y", color: "#6c6" },
    { key: "rx", label: "fr x", color: "#f66", dash: [3, 3] }, { key: "ry", label: "fr y", color: "#6c6", dash: [3, 3] }], "N", 1.0);
  plot("plot-pos", [
    { key: "x", label: "x", color: "#f66" }, { key: "y", label: "y", color: "#6c6" },
    { key: "ix", label: "intent x", color: "#f66", dash: [3, 3] }, { key: "iy", label: "intent y", color: "#6c6", dash: [3, 3] }], "mm", 2.0);
}

// ---------------------------------------------------------------- case editor
function showLimit(r) {
  // the guard is computed by the server for its configuration and rendering method
  // (palpsim.ui.guard); it changes when the method does
  const g = r.stiffness_guard;
  document.getElementById("limit").textContent =
    `Stiffness limit of the '${r.method}' method: Kn, Kt <= ${(r.stiffness_limit_n_per_m / 1000).toFixed(3)} N/mm, the ${g.source}. ` +
    `Stiffer lumps are refused.`;
}
function showRendering(r) {
  if (!r) return;
  S.rendering = r;
  if (S.init?.config) S.init.config.stiffness_limit_n_per_m = r.stiffness_limit_n_per_m;
  const sel = document.getElementById("rendering-method");
  if (sel.options.length !== r.methods.length) {
    sel.textContent = "";
    for (const name of r.methods) { const o = document.createElement("option"); o.value = o.textContent = name; sel.appendChild(o); }
  }
  for (const o of sel.options) {  // a method that renders no lump here is not offered
    const lim = r.limits_n_per_m?.[o.value];
    o.disabled = lim !== undefined && lim <= 0 && o.value !== r.method;
    o.textContent = o.disabled ? `${o.value} (renders no lump here)` : o.value;
  }
  sel.value = r.method;
  sel.disabled = !r.switchable;
  showLimit(r);
}
document.getElementById("rendering-method").addEventListener("change", (ev) => {
  send({ type: "set_rendering", method: ev.target.value });
  // until the server answers (a "rendering" message, or an error), show the method in use
  ev.target.value = S.rendering?.method ?? ev.target.value;
});
function showDevice(d) {
  // which device the loop drives: the simulated device (the pointer moves a virtual
  // finger) or a rig (the trainee's own finger moves the platform)
  const el = document.getElementById("device");
  if (!d) { el.textContent = ""; return; }
  el.textContent = d.simulated ? `driving: ${d.name} (simulated; the pointer is the finger)`
                               : `driving: ${d.name} (rig; your finger moves the platform)`;
  el.dataset.simulated = String(d.simulated);
}
function showNotices(list) {
  // server notices (e.g. the default case was refused): shown, not counted as errors
  S.notices = list || [];
  if (S.notices.length) document.getElementById("errors").textContent = S.notices.join("\n");
}
// a new lump: 1.5 N/mm, or half the guard if that is lower
function newLumpStiffness() {
  const lim = S.init?.config?.stiffness_limit_n_per_m ?? 1500;
  return Math.min(1500, Math.floor(lim / 20) * 10);
}
// The editor edits a draft (S.draft), never the case in use (S.case, what the device
// renders): "apply" sends the draft whole, so a move through x then y is one edit, checked
// once; "revert" drops it. The server's case replaces the draft when this page's edit was
// accepted, and when the draft has no edits.
S.draft = null; S.dirty = false;
function copyCase(c) { return JSON.parse(JSON.stringify(c || { lumps: [] })); }
// hidden: the case of a running exam, shown without its lumps: nothing to edit
let sentDraft = null;  // the draft as "apply" sent it
function setCase(c, mine, hidden, refused) {
  S.case = c; S.caseHidden = !!hidden; rebuildLumps();
  if (refused) { showDraft(""); return; }  // this page's edit was refused: keep its draft
  // this page's accepted edit replaces the draft unless it was edited after "apply"
  const ownEcho = mine && sentDraft !== null && JSON.stringify(S.draft) === sentDraft;
  if (S.caseHidden || ownEcho || !S.dirty) {
    S.draft = copyCase(c); S.dirty = false; sentDraft = null; renderEditor(); renderBedEditor();
    showDraft("");
  } else if (!mine) {
    showDraft("the case in use changed meanwhile (another page, a load or an exam): 'revert' shows it");
  }
}
function markDirty() { S.dirty = true; showDraft(""); if (S.role === "instructor") rebuildLumps(); }
function showDraft(msg) {
  document.getElementById("draft-state").textContent = msg || (S.dirty ? "draft: not applied yet" : "");
  document.getElementById("apply-case").disabled = !S.dirty || S.caseHidden;
  document.getElementById("add-lump").disabled = !!S.caseHidden;
  document.getElementById("revert-case").disabled = !S.dirty;
}
document.getElementById("apply-case").onclick = () => {
  sentDraft = JSON.stringify(S.draft); send({ type: "set_case", case: S.draft });
};
document.getElementById("revert-case").onclick = () => {
  S.draft = copyCase(S.case); S.dirty = false; renderEditor(); renderBedEditor(); showDraft(""); clearError(); rebuildLumps();
};

function num(label, value, step, onChange, cls) {
  const l = document.createElement("label"); l.textContent = label + " ";
  const i = document.createElement("input"); i.type = "number"; i.step = step; i.value = value; if (cls) i.className = cls;
  i.addEventListener("input", () => { const v = parseFloat(i.value); if (Number.isFinite(v)) { onChange(v); markDirty(); } });
  l.appendChild(i); return l;
}
// the draft's description, saved with it (the library shows it beside the case's name)
const descEl = document.getElementById("draft-description");
descEl.addEventListener("input", () => { if (S.draft) { S.draft.description = descEl.value; markDirty(); } });
function renderEditor() {
  if (document.activeElement !== descEl) descEl.value = S.draft?.description || "";
  const box = document.getElementById("lumps"); box.textContent = "";
  (S.draft?.lumps || []).forEach((l, k) => {
    const L = () => S.draft.lumps[k];
    const d = document.createElement("div"); d.className = "lump"; d.dataset.index = k;
    const title = document.createElement("div");
    title.textContent = `#${k} ${l.name || ""} (${l.shape})`;
    const del = document.createElement("button"); del.textContent = "remove"; del.className = "remove";
    del.setAttribute("aria-label", `remove lump #${k}`);
    del.onclick = () => { S.draft.lumps.splice(k, 1); markDirty(); renderEditor(); };
    title.appendChild(document.createTextNode(" ")); title.appendChild(del); d.appendChild(title);
    if (l.shape === "sphere") {
      d.appendChild(num("x mm", (l.center_m[0] * MM).toFixed(1), 0.5, (v) => { L().center_m[0] = v / MM; }, "cx"));
      d.appendChild(num("y mm", (l.center_m[1] * MM).toFixed(1), 0.5, (v) => { L().center_m[1] = v / MM; }, "cy"));
      d.appendChild(num("r mm", (l.radius_m * MM).toFixed(1), 0.5, (v) => { L().radius_m = v / MM; }, "radius"));
    }
    d.appendChild(num("Kn N/mm", (l.normal_stiffness_n_per_m / 1000).toFixed(2), 0.1, (v) => { L().normal_stiffness_n_per_m = v * 1000; }, "kn"));
    d.appendChild(num("Kt N/mm", ((l.tangential_stiffness_n_per_m || 0) / 1000).toFixed(2), 0.1, (v) => { L().tangential_stiffness_n_per_m = v * 1000; }, "kt"));
    // Kt and mu act through the lump's friction proxy (palpsim.tissue.proxy)
    d.appendChild(num("mu", (l.friction_coefficient || 0).toFixed(2), 0.05, (v) => { L().friction_coefficient = v; }, "mu"));
    (l.soft_regions || []).forEach((sr, j) => {
      const R = () => L().soft_regions[j];
      const s = document.createElement("div"); s.className = "note"; s.textContent = `soft region ${j}: `;
      const deg = (Math.atan2(sr.axis[1], sr.axis[0]) * 180) / Math.PI;
      s.appendChild(num("dir deg", deg.toFixed(0), 5, (v) => { R().axis = [Math.cos((v * Math.PI) / 180), Math.sin((v * Math.PI) / 180)]; }));
      s.appendChild(num("half-angle deg", ((sr.half_angle_rad * 180) / Math.PI).toFixed(0), 5, (v) => { R().half_angle_rad = (v * Math.PI) / 180; }));
      s.appendChild(num("Kn N/mm", (sr.normal_stiffness_n_per_m / 1000).toFixed(2), 0.1, (v) => { R().normal_stiffness_n_per_m = v * 1000; }));
      const rm = document.createElement("button"); rm.textContent = "x";
      rm.setAttribute("aria-label", `remove soft region ${j} of lump #${k}`);
      rm.onclick = () => { const c = L(); c.soft_regions.splice(j, 1); if (!c.soft_regions.length) delete c.soft_regions; markDirty(); renderEditor(); };
      s.appendChild(rm); d.appendChild(s);
    });
    const addSoft = document.createElement("button"); addSoft.textContent = "+ soft region";
    addSoft.setAttribute("aria-label", `add a soft region to lump #${k}`);
    addSoft.onclick = () => {
      const c = L(); (c.soft_regions ||= []).push({ axis: [0, 1], half_angle_rad: Math.PI / 4, normal_stiffness_n_per_m: c.normal_stiffness_n_per_m / 2 });
      markDirty(); renderEditor();
    };
    d.appendChild(addSoft);
    box.appendChild(d);
  });
}
// where "+ lump" puts a new 8 mm lump: the first grid point clear of the other lumps (by
// 1 mm), of the finger's start point and of the stroke's edge (the server's validation)
const NEW_LUMP_R_M = 0.004;
function freeSpot() {
  const lim = (S.init?.config?.finger_limit_m ?? 0.021) + 0.002 - 0.005 - NEW_LUMP_R_M - 0.0005;
  const others = (S.draft?.lumps || []).filter((l) => l.center_m && l.radius_m);
  for (let y = lim; y >= -lim; y -= 0.003) for (let x = -lim; x <= lim; x += 0.003) {
    if (Math.hypot(x, y + 0.018) < NEW_LUMP_R_M + 0.004) continue;
    if (others.every((l) => Math.hypot(x - l.center_m[0], y - l.center_m[1]) > l.radius_m + NEW_LUMP_R_M + 0.001)) return [x, y];
  }
  return null;
}
document.getElementById("add-lump").onclick = () => {
  S.draft.lumps ||= [];
  const at = freeSpot();
  if (!at) { showError("+ lump: no free place left for an 8 mm lump"); return; }
  S.draft.lumps.push({ shape: "sphere", name: `lump${S.draft.lumps.length + 1}`, center_m: [Number(at[0].toFixed(4)), Number(at[1].toFixed(4))],
                      radius_m: NEW_LUMP_R_M, normal_stiffness_n_per_m: newLumpStiffness(), tangential_stiffness_n_per_m: 0 });
  markDirty(); renderEditor();
};
document.getElementById("download").onclick = () => send({ type: "get_case_toml" });
document.getElementById("upload").addEventListener("change", async (ev) => {
  const f = ev.target.files[0]; if (!f) return;
  send({ type: "load_case_toml", toml: await f.text() }); ev.target.value = "";
});
// the case library: save (the case in use; a saved name is replaced only after a
// confirmation), load, rename, delete (after a confirmation), with each case's description
const caseName = () => document.getElementById("case-name").value.trim();
const chosenCase = () => document.getElementById("case-list").value;
function ask(rowId, text, onYes) {
  const row = document.getElementById(rowId);
  row.querySelector(".ask-text").textContent = text; row.hidden = false;
  row.querySelector(".ask-yes").onclick = () => { row.hidden = true; onYes(); };
  row.querySelector(".ask-no").onclick = () => { row.hidden = true; };
}
// saving keeps the draft on the server; it never applies it to the device
document.getElementById("save-case").onclick = () => {
  if (!caseName()) { showError("save: give the case a name"); return; }
  send({ type: "save_case", name: caseName(), case: S.draft });
};
// the instructor's load: into the private draft, not onto the device
function onDraft(m) {
  S.draft = copyCase(m.case); S.dirty = true; sentDraft = null; renderEditor(); renderBedEditor();
  showDraft(`'${m.name}' loaded into your draft (drawn here only): not applied to the device`); rebuildLumps();
}
document.getElementById("load-case").onclick = () => { if (chosenCase()) send({ type: "load_case", name: chosenCase() }); };
document.getElementById("rename-case").onclick = () => {
  if (!chosenCase() || !caseName()) { showError("rename: choose a saved case and type the new name"); return; }
  send({ type: "rename_case", name: chosenCase(), new_name: caseName() });
};
document.getElementById("delete-case").onclick = () => {
  const n = chosenCase(); if (!n) return;
  ask("delete-row", `delete the saved case ${n}?`, () => send({ type: "delete_case", name: n }));
};
function onCaseExists(m) {
  ask("overwrite-row", `a case named ${m.name} is saved already: replace it?`,
      () => send({ type: "save_case", name: m.name, overwrite: true, case: S.draft }));
}
function onCases(m) {
  if (m.saved || m.deleted || m.renamed) clearError();
  fillCaseList(m.cases, m.descriptions); fillAssignCases(m.cases);
  if (m.saved) note(`saved ${m.saved}`);
  if (m.deleted) note(`deleted ${m.deleted}`);
  if (m.renamed) note(`renamed ${m.renamed[0]} to ${m.renamed[1]}`);
}
S.caseDescriptions = {};
function fillCaseList(names, descriptions) {
  const sel = document.getElementById("case-list"), keep = sel.value; sel.textContent = "";
  S.caseDescriptions = descriptions || {};
  for (const n of names || []) {
    const o = document.createElement("option"); o.value = o.textContent = n;
    o.title = S.caseDescriptions[n] || ""; sel.appendChild(o);
  }
  if ((names || []).includes(keep)) sel.value = keep;
  describeChosen();
}
function describeChosen() {
  const n = chosenCase();
  document.getElementById("case-description").textContent = n ? (S.caseDescriptions[n] || "(no description)") : "";
}
document.getElementById("case-list").addEventListener("change", describeChosen);
function downloadText(name, text) {
  const a = document.createElement("a");
  a.href = URL.createObjectURL(new Blob([text], { type: "application/toml" })); a.download = name; a.click();
  setTimeout(() => URL.revokeObjectURL(a.href), 1000);
}

// ---------------------------------------------------------------- recording, reset
document.getElementById("record").onclick = () => send({ type: "record", on: !S.lastState?.recording });
function onRecording(m) {
  const info = document.getElementById("rec-info"); info.textContent = "";
  if (m.on) { info.textContent = `recording to ${m.name}`; return; }
  if (m.name) {
    const a = document.createElement("a");
    const q = new URLSearchParams(); if (token) q.set("token", token); if (instructor) q.set("instructor", instructor);
    a.href = `/recordings/${encodeURIComponent(m.name)}` + (q.toString() ? `?${q}` : "");
    a.textContent = `download ${m.name}`; a.style.color = "#8cf"; info.appendChild(a);
  }
}
document.getElementById("reset").onclick = () => send({ type: "reset" });

// ---------------------------------------------------------------- exam (blind: the server hides the lumps)
S.exam = { active: false, mine: false, markers: [], result: null, shownResult: null };
S.overlay = { markers: 0, truth: 0, pairs: 0 };
// the instructor's page across trainees: for the instructor, or everyone without roles
function showInstructorLink(role) {
  const a = document.getElementById("instructor-link"), q = new URLSearchParams();
  if (token) q.set("token", token);
  if (instructor) q.set("instructor", instructor);
  a.href = "/instructor" + (q.toString() ? `?${q}` : "");
  a.hidden = !(role === "instructor" || role === "user");
}
// what the exam box offers: the instructor assigns, a trainee starts what was assigned
// (nothing else), a page without roles starts its own
function showRole(m) {
  const role = m.role, mine = m.my_exam;
  document.getElementById("exam-assign").hidden = role !== "instructor";
  document.getElementById("exam-self").hidden = role !== "user";
  const assigned = document.getElementById("exam-assigned");
  assigned.hidden = role !== "trainee";
  assigned.textContent = mine ? `${mine.trainee}: an exam is assigned to you` : "practice: no exam is assigned to this page (your instructor gives you an exam link)";
  document.getElementById("start-exam").hidden = role === "instructor" || (role === "trainee" && !mine);
  fillAssignCases(m.cases);
  if (mine && mine.running) { S.exam.mine = true; showMarkers(mine.markers); }
}
function fillAssignCases(names) {
  const sel = document.getElementById("assign-case"), keep = sel.value; sel.textContent = "";
  for (const d of ["easy", "medium", "hard"]) sel.add(new Option(`new ${d} case`, `generated:${d}`));
  for (const n of names || []) sel.add(new Option(`saved: ${n}`, `case:${n}`));
  if (keep) sel.value = keep;
}
document.getElementById("assign-exam").onclick = () => {
  const who = document.getElementById("assign-trainee").value.trim(), v = document.getElementById("assign-case").value;
  if (!who) { showError("assign exam: give the trainee's name"); return; }
  const msg = { type: "assign_exam", trainee: who };
  if (v.startsWith("case:")) msg.case = v.slice(5); else msg.difficulty = v.slice(10);
  send(msg);
};
function showAssigned(m) {
  const info = document.getElementById("assign-info"); info.textContent = "";
  const a = document.createElement("a"), u = new URL(m.link, location.href);
  if (token) u.searchParams.set("token", token);
  a.href = u.toString(); a.id = "assign-link"; a.target = "_blank"; a.textContent = `exam link for ${m.trainee} (${m.case})`;
  info.appendChild(a);
}
function showExam(e) {
  if (!e) return;
  if (e.key) keepExamKey(e.key);
  const mine = !!e.active && (e.mine !== undefined ? !!e.mine : S.exam.mine);
  S.exam.active = !!e.active; S.exam.mine = mine;
  document.getElementById("exam-idle").hidden = !!e.active;
  document.getElementById("exam-live").hidden = !mine;
  // a new exam (of any page), or one that ended without a result here: no old overlay
  if ((e.active && e.mine !== undefined) || e.abandoned) {
    document.getElementById("exam-result").hidden = true; S.exam.shownResult = null; updateLumpVisibility();
    if (!mine || e.mine) showMarkers([]);
  }
  const box = document.getElementById("exam-notice");
  if (e.abandoned) {
    box.textContent = `exam of ${e.trainee} abandoned: ${e.cause}`;
    if (S.exam.mine) {  // this page's exam: its link is spent
      keepExamKey(null);
      if (S.role === "trainee") {
        document.getElementById("exam-assigned").textContent = "exam abandoned: your instructor gives you the next one";
        document.getElementById("start-exam").hidden = true;
      }
    }
    S.exam.mine = false; document.getElementById("exam-live").hidden = true;
  } else if (e.active && e.paused) box.textContent = `exam paused: ${e.paused}`;
  else if (e.active && !mine) box.textContent = `exam of ${e.trainee} running: the case is fixed until it ends`;
  else if (e.active) box.textContent = "";
}
// what the overlay shows: [{x, y, r} in mm] of markers and truth, and matched pairs
function overlayItems() {
  const r = S.exam.shownResult;
  const mk = (r ? r.markers : S.exam.markers) || [];
  const markers = mk.map((m) => ({ x: m.x_m * MM, y: m.y_m * MM, r: m.radius_m ? m.radius_m * MM : MARKER_DEFAULT_R_MM }));
  const truth = r ? r.scores.truth.map((l) => ({ name: l.name, x: l.x_m * MM, y: l.y_m * MM, r: l.radius_m * MM })) : [];
  const pairs = [];
  if (r) for (const q of r.scores.matches) {
    const l = truth[q.lump_index], m = markers[q.marker];  // by index: names may repeat
    if (l && m) pairs.push([m, l]);
  }
  return { markers, truth, pairs };
}
function rebuildOverlay() {
  for (const ch of [...overlayGroup.children]) { overlayGroup.remove(ch); ch.geometry?.dispose(); }
  const o = overlayItems();
  const ring = (c, mat) => {
    const m = new THREE.Mesh(new THREE.RingGeometry(Math.max(0.3, c.r - 0.4), c.r + 0.4, 48), mat);
    m.position.set(c.x, c.y, 0.25); overlayGroup.add(m);
  };
  o.markers.forEach((c) => ring(c, markerMat));
  o.truth.forEach((c) => ring(c, truthMat));
  for (const [m, l] of o.pairs)
    overlayGroup.add(new THREE.Line(new THREE.BufferGeometry().setFromPoints(
      [new THREE.Vector3(m.x, m.y, 0.3), new THREE.Vector3(l.x, l.y, 0.3)]), pairMat));
  S.overlay = { markers: o.markers.length, truth: o.truth.length, pairs: o.pairs.length };
}
function drawOverlay2d(c, X, Y, k) {
  const o = overlayItems();
  c.lineWidth = 2;
  for (const [list, colour] of [[o.markers, PALETTE.marker], [o.truth, PALETTE.truth]]) {
    c.strokeStyle = colour;
    for (const q of list) { c.beginPath(); c.arc(X(q.x), Y(q.y), q.r * k, 0, 2 * Math.PI); c.stroke(); }
  }
  c.strokeStyle = PALETTE.pair; c.beginPath();
  for (const [m, l] of o.pairs) { c.moveTo(X(m.x), Y(m.y)); c.lineTo(X(l.x), Y(l.y)); }
  c.stroke();
}
function showMarkers(list) {
  S.exam.markers = list; rebuildOverlay();
  const ol = document.getElementById("marker-list"); ol.textContent = "";
  list.forEach((m, k) => {
    const li = document.createElement("li");
    li.textContent = `${(m.x_m * MM).toFixed(1)}, ${(m.y_m * MM).toFixed(1)} mm` + (m.radius_m ? `, ${(2 * m.radius_m * MM).toFixed(0)} mm` : "") + (m.hardness ? `, ${m.hardness}` : "") + " ";
    const rm = document.createElement("button"); rm.textContent = "remove"; rm.onclick = () => send({ type: "remove_marker", index: k });
    rm.setAttribute("aria-label", `remove marker ${k + 1}`);
    li.appendChild(rm); ol.appendChild(li);
  });
}
document.getElementById("start-exam").onclick = () => {
  if (S.role !== "user") { send({ type: "start_exam" }); return; }  // the assigned exam
  send({ type: "start_exam", trainee: document.getElementById("trainee").value.trim() || "trainee",
         difficulty: document.getElementById("exam-difficulty").value });
};
// a marker where the trainee aims: the finger's intended position (the server takes it
// when the message has none), not where the lump pushed the platform
document.getElementById("mark").onclick = () => {
  const d = parseFloat(document.getElementById("mark-size").value), h = document.getElementById("mark-hardness").value;
  const msg = { type: "place_marker" };
  if (Number.isFinite(d) && d > 0) msg.radius_m = d / 2 / MM;
  if (h) msg.hardness = h;
  send(msg);
};
document.getElementById("finish-exam").onclick = () => send({ type: "finish_exam" });
// the force profile of the exam: |force on the finger| (N) over time (s), the mean in
// contact dashed
function forceProfileFigure(r) {
  const p = r.force_profile, fig = document.createElement("figure"), cap = document.createElement("figcaption");
  cap.textContent = "force on the finger (N) over the exam (s); dashed: the mean in contact";
  const cv = document.createElement("canvas"); cv.width = 360; cv.height = 120; cv.className = "force-profile";
  cv.dataset.points = String(p.force_n.length); cv.dataset.max = String(Math.max(0, ...p.force_n));
  cv.setAttribute("aria-label", cap.textContent);
  const c = cv.getContext("2d"), T = Math.max(1e-3, p.time_s[p.time_s.length - 1] || 0);
  const F = Math.max(0.5, ...p.force_n) * 1.1, X = (t) => 30 + (t / T) * 320, Y = (f) => 110 - (f / F) * 100;
  c.fillStyle = "#0e1013"; c.fillRect(0, 0, 360, 120);
  c.fillStyle = "#99a"; c.font = "10px sans-serif"; c.fillText(`${F.toFixed(1)} N`, 2, 14); c.fillText(`${T.toFixed(0)} s`, 330, 118);
  c.strokeStyle = "#ffa020"; c.lineWidth = 1.5; c.beginPath();
  p.force_n.forEach((f, i) => (i ? c.lineTo(X(p.time_s[i]), Y(f)) : c.moveTo(X(p.time_s[i]), Y(f))));
  c.stroke();
  const mean = r.scores.force.mean_in_contact_n;
  if (mean > 0) { c.setLineDash([4, 3]); c.strokeStyle = "#ddd"; c.beginPath(); c.moveTo(30, Y(mean)); c.lineTo(350, Y(mean)); c.stroke(); c.setLineDash([]); }
  fig.appendChild(cap); fig.appendChild(cv); return fig;
}
// the feedback maps: covered cells (green), the lumps (red), the markers (blue), mm
function coverageFigure(r, level, title) {
  const m = r.coverage_map, rows = level ? m.by_level[level] : m.rows, n = rows.length;
  const fig = document.createElement("figure"), cap = document.createElement("figcaption");
  cap.textContent = `coverage map: ${title} (green; lumps red, markers blue; +-${(m.half_m * MM).toFixed(0)} mm)`;
  const cv = document.createElement("canvas"); cv.width = cv.height = 200;
  cv.className = "coverage-map"; cv.dataset.level = level || "all";
  cv.dataset.covered = String(rows.reduce((k, row) => k + [...row].filter((c) => c === "1").length, 0));
  cv.dataset.cells = String(n * n); cv.setAttribute("aria-label", cap.textContent);
  const c = cv.getContext("2d"), px = 200 / n, X = (x) => ((x + m.half_m) / (2 * m.half_m)) * 200,
        Y = (y) => 200 - ((y + m.half_m) / (2 * m.half_m)) * 200;
  c.fillStyle = "#0e1013"; c.fillRect(0, 0, 200, 200); c.fillStyle = "#3c8c4c";
  rows.forEach((row, i) => { for (let j = 0; j < n; j++) if (row[j] === "1") c.fillRect(j * px, 200 - (i + 1) * px, px + 0.5, px + 0.5); });
  c.lineWidth = 2;
  for (const [list, colour] of [[r.scores.truth, "#ff4040"], [r.markers, "#4080ff"]]) {
    c.strokeStyle = colour;
    for (const q of list) {
      const rad = (q.radius_m || MARKER_DEFAULT_R_MM / MM) / (2 * m.half_m) * 200;
      c.beginPath(); c.arc(X(q.x_m), Y(q.y_m), rad, 0, 2 * Math.PI); c.stroke();
    }
  }
  fig.appendChild(cap); fig.appendChild(cv); return fig;
}
function closeResult() {
  S.exam.shownResult = null; rebuildOverlay(); updateLumpVisibility();
  document.getElementById("exam-result").hidden = true;
}
function showResult(r) {
  keepExamKey(null); S.exam.mine = false;
  if (S.role === "trainee") {  // the link is spent: nothing left to start here
    document.getElementById("exam-assigned").textContent = "exam finished: your instructor gives you the next one";
    document.getElementById("start-exam").hidden = true;
  }
  S.exam.result = r; S.exam.shownResult = r; rebuildOverlay(); updateLumpVisibility();
  const s = r.scores, box = document.getElementById("exam-result"); box.hidden = false; box.textContent = "";
  const h = document.createElement("h3"); h.textContent = `Result: ${r.trainee}, ${r.case}`; box.appendChild(h);
  const close = document.createElement("button"); close.id = "close-result"; close.textContent = "close the result (show the practice case)";
  close.onclick = closeResult; box.appendChild(close);
  const rows = [["lumps found", `${s.detected} of ${s.n_lumps}`, "detected", s.detected], ["missed", `${s.missed}`, "missed", s.missed],
    ["false positives", `${s.false_positives}`, "false_positives", s.false_positives],
    ["localisation error", s.localisation_error_mm == null ? "-" : `${s.localisation_error_mm.toFixed(1)} mm`, "localisation_error_mm", s.localisation_error_mm],
    ["diameter error", s.diameter_error_mm == null ? "-" : `${s.diameter_error_mm.toFixed(1)} mm`, "diameter_error_mm", s.diameter_error_mm],
    ["coverage", `${(100 * s.coverage_fraction).toFixed(0)} %`, "coverage_fraction", s.coverage_fraction],
    ...Object.entries(s.coverage_by_level || {}).map(([lv, v]) =>
      [`coverage, ${lv} pressing`, `${(100 * v).toFixed(0)} %`, `coverage_${lv}`, v]),
    ["vertical-strip pattern", `${(100 * s.strip_adherence).toFixed(0)} % (100 %: up-and-down strips side by side, each overlapping the last; 0 %: none)`, "strip_adherence", s.strip_adherence],
    ["time", `${s.duration_s.toFixed(1)} s`, "duration_s", s.duration_s],
    ["largest force", `${s.force.max_n.toFixed(2)} N`, "max_force_n", s.force.max_n],
    ["mean force in contact", `${s.force.mean_in_contact_n.toFixed(2)} N`, "mean_in_contact_n", s.force.mean_in_contact_n],
    ["time in contact", `${s.force.contact_time_s.toFixed(1)} s`, "contact_time_s", s.force.contact_time_s]];
  const t = document.createElement("table"); t.id = "scores";
  for (const [label, text, key, value] of rows) {
    const tr = document.createElement("tr"); tr.dataset.key = key; tr.dataset.value = value == null ? "" : String(value);
    const a = document.createElement("td"); a.textContent = label; const b = document.createElement("td"); b.textContent = text;
    tr.appendChild(a); tr.appendChild(b); t.appendChild(tr);
  }
  box.appendChild(t);
  // the truth beside the markers (the device returns to its previous case)
  const tt = document.createElement("table"); tt.id = "truth";
  const hd = document.createElement("tr"); hd.innerHTML = "<th>lump</th><th>x, y mm</th><th>diameter mm</th><th>your marker</th>"; tt.appendChild(hd);
  for (const l of s.truth) {
    const m = s.matches.find((q) => q.lump_index === s.truth.indexOf(l));
    const tr = document.createElement("tr");
    for (const text of [l.name, `${(l.x_m * MM).toFixed(1)}, ${(l.y_m * MM).toFixed(1)}`, (2 * l.radius_m * MM).toFixed(1),
                        m ? `#${m.marker + 1}, ${m.distance_mm.toFixed(1)} mm off` : "missed"]) {
      const td = document.createElement("td"); td.textContent = text; tr.appendChild(td);
    }
    tt.appendChild(tr);
  }
  box.appendChild(tt);
  if (r.force_profile) box.appendChild(forceProfileFigure(r));
  if (r.coverage_map) box.appendChild(coverageFigure(r, "", "where the fingertip's pad passed"));
  for (const lv of Object.keys(r.coverage_map?.by_level || {}))
    box.appendChild(coverageFigure(r, lv, `${lv} pressing`));
  const a = document.createElement("a"); a.id = "exam-recording"; a.dataset.name = r.recording;
  const dq = new URLSearchParams({ exam_key: r.recording_key }); if (token) dq.set("token", token);
  a.href = `/recordings/${encodeURIComponent(r.recording)}?${dq}`;
  a.textContent = `the exam's recording (${r.recording})`; a.style.color = "#8cf"; box.appendChild(a);
  document.getElementById("exam-live").hidden = true; document.getElementById("exam-idle").hidden = false;
}

connect();
