"""The viewer's HTML page: a hand-written WebGL 1 player with no JavaScript dependency.

``PAGE`` holds the placeholders ``__TITLE__`` (HTML-escaped) and ``__DATA__`` (a JSON object,
``<`` escaped) that ``viewer.write_viewer`` fills. The data's blobs are base64 of gzip; the page
inflates them with the browser's ``DecompressionStream`` (Chromium 80+, Firefox 113+, Safari
16.4+), so everything it needs is inside the one file and it opens from disk (file://), where
browsers refuse ``fetch`` of local files.
"""

PAGE = r"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>__TITLE__</title>
<style>
  html, body { margin: 0; height: 100%; overflow: hidden; background: #f4f4f2; font: 13px sans-serif; }
  canvas { display: block; width: 100%; height: 100%; cursor: grab; }
  #bar { position: absolute; left: 0; right: 0; bottom: 0; display: flex; gap: 8px; align-items: center;
         padding: 6px 10px; background: rgba(255, 255, 255, 0.85); }
  #scrub { flex: 1; }
  #title { position: absolute; left: 10px; top: 8px; color: #333; }
  #error { position: absolute; left: 10px; top: 30px; color: #b00; white-space: pre-wrap; }
</style>
</head>
<body>
<canvas id="view"></canvas>
<div id="title">__TITLE__</div>
<div id="error"></div>
<div id="bar">
  <select id="motion" title="motion"></select>
  <button id="play" title="play / pause (space)">pause</button>
  <input id="scrub" type="range" min="0" max="0" value="0" step="1" title="frame">
  <select id="speed" title="speed">
    <option value="0.25">0.25x</option><option value="0.5">0.5x</option>
    <option value="1" selected>1x</option><option value="2">2x</option>
  </select>
  <span id="clock"></span>
</div>
<script id="pykin-data" type="application/json">__DATA__</script>
<script>
"use strict";
(function () {
  const viewer = { ready: false, error: null, frame: 0, frameCount: 0, motion: null, motions: [], drawn: 0 };
  window.pykinViewer = viewer;
  const errorBox = document.getElementById("error");
  function fail(message) {
    viewer.error = String(message);
    errorBox.textContent = "viewer error: " + message;
  }
  window.addEventListener("error", (event) => fail(event.message));
  window.addEventListener("unhandledrejection", (event) => fail(event.reason));

  const DATA = JSON.parse(document.getElementById("pykin-data").textContent);
  const canvas = document.getElementById("view");
  const gl = canvas.getContext("webgl", { antialias: true, preserveDrawingBuffer: true });
  if (!gl) { fail("WebGL is not available in this browser"); return; }
  const uintIndices = gl.getExtension("OES_element_index_uint");

  // ---- data --------------------------------------------------------------------------------
  const blobCache = new Map();
  async function blob(id) {
    if (!blobCache.has(id)) {
      if (typeof DecompressionStream === "undefined") throw new Error("this browser lacks DecompressionStream (needs Chromium 80+, Firefox 113+ or Safari 16.4+)");
      const text = atob(DATA.blobs[id]);
      const bytes = new Uint8Array(text.length);
      for (let i = 0; i < text.length; i++) bytes[i] = text.charCodeAt(i);
      const stream = new Blob([bytes]).stream().pipeThrough(new DecompressionStream("gzip"));
      blobCache.set(id, new Response(stream).arrayBuffer());
    }
    return blobCache.get(id);
  }

  // Body positions: uint16 per coordinate, frame-to-frame deltas mod 2^16, low bytes then high bytes.
  async function bodyFrames(entry) {
    const bytes = new Uint8Array(await blob(entry.body.positions));
    const n = entry.frames * entry.body.vertexCount * 3, per = entry.body.vertexCount * 3;
    const q = new Uint16Array(n);
    for (let k = 0; k < n; k++) q[k] = bytes[k] | (bytes[n + k] << 8);
    for (let k = per; k < n; k++) q[k] = (q[k] + q[k - per]) & 0xffff;
    return q;
  }

  // ---- GL helpers --------------------------------------------------------------------------
  function shader(type, source) {
    const s = gl.createShader(type);
    gl.shaderSource(s, source);
    gl.compileShader(s);
    if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(s));
    return s;
  }
  const program = gl.createProgram();
  gl.attachShader(program, shader(gl.VERTEX_SHADER,
    "attribute vec3 position; attribute vec3 normal; uniform mat4 viewProj; varying vec3 vNormal;" +
    "void main() { vNormal = normal; gl_Position = viewProj * vec4(position, 1.0); }"));
  gl.attachShader(program, shader(gl.FRAGMENT_SHADER,
    "precision mediump float; uniform vec3 color; uniform vec3 light; uniform float lit; varying vec3 vNormal;" +
    // abs(): two-sided lambert, so a face lights the same whichever way its winding points.
    "void main() { float d = abs(dot(normalize(vNormal), light));" +
    "  gl_FragColor = vec4(mix(color, color * (0.35 + 0.65 * d), lit), 1.0); }"));
  gl.linkProgram(program);
  if (!gl.getProgramParameter(program, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(program));
  const loc = {
    position: gl.getAttribLocation(program, "position"), normal: gl.getAttribLocation(program, "normal"),
    viewProj: gl.getUniformLocation(program, "viewProj"), color: gl.getUniformLocation(program, "color"),
    light: gl.getUniformLocation(program, "light"), lit: gl.getUniformLocation(program, "lit"),
  };

  function arrayBuffer(data, usage) {
    const b = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, b);
    gl.bufferData(gl.ARRAY_BUFFER, data, usage || gl.STATIC_DRAW);
    return b;
  }
  // A static mesh drawn unindexed with flat normals (boxes and objects look crisp that way).
  function flatMesh(vertices, faces, color) {
    const pos = new Float32Array(faces.length * 3), nor = new Float32Array(faces.length * 3);
    for (let f = 0; f < faces.length; f += 3) {
      const a = faces[f] * 3, b = faces[f + 1] * 3, c = faces[f + 2] * 3;
      const ux = vertices[b] - vertices[a], uy = vertices[b + 1] - vertices[a + 1], uz = vertices[b + 2] - vertices[a + 2];
      const vx = vertices[c] - vertices[a], vy = vertices[c + 1] - vertices[a + 1], vz = vertices[c + 2] - vertices[a + 2];
      let nx = uy * vz - uz * vy, ny = uz * vx - ux * vz, nz = ux * vy - uy * vx;
      const l = Math.hypot(nx, ny, nz) || 1;
      nx /= l; ny /= l; nz /= l;
      for (let k = 0; k < 3; k++) {
        const v = faces[f + k] * 3, o = (f + k) * 3;
        pos[o] = vertices[v]; pos[o + 1] = vertices[v + 1]; pos[o + 2] = vertices[v + 2];
        nor[o] = nx; nor[o + 1] = ny; nor[o + 2] = nz;
      }
    }
    return { position: arrayBuffer(pos), normal: arrayBuffer(nor), count: faces.length, mode: gl.TRIANGLES, color, lit: 1 };
  }
  function lineMesh(points, color) {
    return { position: arrayBuffer(points), normal: arrayBuffer(new Float32Array(points.length)), count: points.length / 3, mode: gl.LINES, color, lit: 0 };
  }

  // ---- scene of one motion -----------------------------------------------------------------
  const scenes = new Map();
  async function sceneOf(entry) {
    if (scenes.has(entry.name)) return scenes.get(entry.name);
    const faces32 = new Uint32Array(await blob(entry.body.faces));
    const V = entry.body.vertexCount;
    const useUint = V > 65535;
    if (useUint && !uintIndices) throw new Error("the body mesh has more than 65535 vertices and this WebGL lacks OES_element_index_uint");
    const faces = useUint ? faces32 : Uint16Array.from(faces32);
    const index = gl.createBuffer();
    gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, index);
    gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, faces, gl.STATIC_DRAW);
    const statics = [];
    for (const part of entry.statics) {
      const vertices = new Float32Array(await blob(part.vertices));
      const partFaces = new Uint32Array(await blob(part.faces));
      statics.push(flatMesh(vertices, partFaces, part.color));
    }
    const [lo, hi] = entry.bounds;
    // Ground: a pale quad just below z = 0 and a 0.5 m grid just above it, over the scene plus a margin.
    const step = 0.5, x0 = Math.floor(lo[0] / step - 2) * step, x1 = Math.ceil(hi[0] / step + 2) * step;
    const y0 = Math.floor(lo[1] / step - 2) * step, y1 = Math.ceil(hi[1] / step + 2) * step;
    const lines = [];
    for (let x = x0; x <= x1 + 1e-6; x += step) lines.push(x, y0, 0.001, x, y1, 0.001);
    for (let y = y0; y <= y1 + 1e-6; y += step) lines.push(x0, y, 0.001, x1, y, 0.001);
    const quad = new Float32Array([x0, y0, -0.002, x1, y0, -0.002, x1, y1, -0.002, x0, y1, -0.002]);
    const ground = flatMesh(quad, new Uint32Array([0, 1, 2, 0, 2, 3]), [0.86, 0.86, 0.84]);
    ground.lit = 0;
    const scene = {
      entry, q: await bodyFrames(entry), faces: faces32, index, indexType: useUint ? gl.UNSIGNED_INT : gl.UNSIGNED_SHORT,
      positions: new Float32Array(V * 3), normals: new Float32Array(V * 3),
      positionBuffer: arrayBuffer(new Float32Array(V * 3), gl.DYNAMIC_DRAW), normalBuffer: arrayBuffer(new Float32Array(V * 3), gl.DYNAMIC_DRAW),
      statics, ground, grid: lineMesh(new Float32Array(lines), [0.62, 0.62, 0.6]),
    };
    scenes.set(entry.name, scene);
    return scene;
  }

  // Dequantise frame t into scene.positions and recompute smooth vertex normals.
  function poseBody(scene, t) {
    const V = scene.entry.body.vertexCount, lo = scene.entry.body.lo, st = scene.entry.body.step;
    const q = scene.q, p = scene.positions, n = scene.normals, faces = scene.faces, base = t * V * 3;
    for (let v = 0; v < V * 3; v += 3) {
      p[v] = lo[0] + st[0] * q[base + v]; p[v + 1] = lo[1] + st[1] * q[base + v + 1]; p[v + 2] = lo[2] + st[2] * q[base + v + 2];
    }
    n.fill(0);
    for (let f = 0; f < faces.length; f += 3) {
      const a = faces[f] * 3, b = faces[f + 1] * 3, c = faces[f + 2] * 3;
      const ux = p[b] - p[a], uy = p[b + 1] - p[a + 1], uz = p[b + 2] - p[a + 2];
      const vx = p[c] - p[a], vy = p[c + 1] - p[a + 1], vz = p[c + 2] - p[a + 2];
      const nx = uy * vz - uz * vy, ny = uz * vx - ux * vz, nz = ux * vy - uy * vx;
      for (const w of [a, b, c]) { n[w] += nx; n[w + 1] += ny; n[w + 2] += nz; }
    }
    gl.bindBuffer(gl.ARRAY_BUFFER, scene.positionBuffer);
    gl.bufferSubData(gl.ARRAY_BUFFER, 0, p);
    gl.bindBuffer(gl.ARRAY_BUFFER, scene.normalBuffer);
    gl.bufferSubData(gl.ARRAY_BUFFER, 0, n);
  }

  // ---- camera (orbit about the scene's centre; column-major matrices) -----------------------
  const camera = { yaw: -1.1, pitch: 0.35, distance: 4, target: [0, 0, 1] };
  function viewProjection() {
    const aspect = canvas.width / Math.max(canvas.height, 1), f = 1 / Math.tan(Math.PI / 8), near = 0.05, far = 200;
    const cp = Math.cos(camera.pitch), t = camera.target;
    const eye = [t[0] + camera.distance * cp * Math.cos(camera.yaw), t[1] + camera.distance * cp * Math.sin(camera.yaw), t[2] + camera.distance * Math.sin(camera.pitch)];
    let zx = eye[0] - t[0], zy = eye[1] - t[1], zz = eye[2] - t[2];
    let l = Math.hypot(zx, zy, zz); zx /= l; zy /= l; zz /= l;
    let xx = -zy, xy = zx, xz = 0;  // up = +Z: x = up x z
    l = Math.hypot(xx, xy) || 1; xx /= l; xy /= l;
    const yx = zy * xz - zz * xy, yy = zz * xx - zx * xz, yz = zx * xy - zy * xx;
    const view = [xx, yx, zx, 0, xy, yy, zy, 0, xz, yz, zz, 0,
      -(xx * eye[0] + xy * eye[1] + xz * eye[2]), -(yx * eye[0] + yy * eye[1] + yz * eye[2]), -(zx * eye[0] + zy * eye[1] + zz * eye[2]), 1];
    const proj = [f / aspect, 0, 0, 0, 0, f, 0, 0, 0, 0, (far + near) / (near - far), -1, 0, 0, 2 * far * near / (near - far), 0];
    const m = new Float32Array(16);
    for (let c = 0; c < 4; c++) for (let r = 0; r < 4; r++) {
      let s = 0;
      for (let k = 0; k < 4; k++) s += proj[k * 4 + r] * view[c * 4 + k];
      m[c * 4 + r] = s;
    }
    // Light from over the viewer's shoulder.
    const light = [zx + 0.3 * xx, zy + 0.3 * xy, zz + 0.6];
    l = Math.hypot(...light);
    return { m, light: light.map((v) => v / l) };
  }
  function frameCamera(entry) {
    const [lo, hi] = entry.bounds;
    camera.target = [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2];
    camera.distance = 1.3 * Math.max(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2], 1.5) + 1;
  }

  // ---- drawing -----------------------------------------------------------------------------
  let current = null;
  function drawMesh(mesh) {
    gl.bindBuffer(gl.ARRAY_BUFFER, mesh.position);
    gl.vertexAttribPointer(loc.position, 3, gl.FLOAT, false, 0, 0);
    gl.bindBuffer(gl.ARRAY_BUFFER, mesh.normal);
    gl.vertexAttribPointer(loc.normal, 3, gl.FLOAT, false, 0, 0);
    gl.uniform3fv(loc.color, mesh.color);
    gl.uniform1f(loc.lit, mesh.lit);
    gl.drawArrays(mesh.mode, 0, mesh.count);
  }
  function draw() {
    const width = Math.floor(canvas.clientWidth * devicePixelRatio), height = Math.floor(canvas.clientHeight * devicePixelRatio);
    if (canvas.width !== width || canvas.height !== height) { canvas.width = width; canvas.height = height; }
    gl.viewport(0, 0, canvas.width, canvas.height);
    gl.clearColor(0.957, 0.957, 0.949, 1);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    gl.enable(gl.DEPTH_TEST);
    if (!current) return;
    gl.useProgram(program);
    const { m, light } = viewProjection();
    gl.uniformMatrix4fv(loc.viewProj, false, m);
    gl.uniform3fv(loc.light, light);
    gl.enableVertexAttribArray(loc.position);
    gl.enableVertexAttribArray(loc.normal);
    drawMesh(current.ground);
    drawMesh(current.grid);
    for (const mesh of current.statics) drawMesh(mesh);
    gl.bindBuffer(gl.ARRAY_BUFFER, current.positionBuffer);
    gl.vertexAttribPointer(loc.position, 3, gl.FLOAT, false, 0, 0);
    gl.bindBuffer(gl.ARRAY_BUFFER, current.normalBuffer);
    gl.vertexAttribPointer(loc.normal, 3, gl.FLOAT, false, 0, 0);
    gl.uniform3fv(loc.color, current.entry.body.color);
    gl.uniform1f(loc.lit, 1);
    gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, current.index);
    gl.drawElements(gl.TRIANGLES, current.faces.length, current.indexType, 0);
    viewer.drawn += 1;
  }

  // ---- controls ----------------------------------------------------------------------------
  const ui = { motion: document.getElementById("motion"), play: document.getElementById("play"), scrub: document.getElementById("scrub"),
    speed: document.getElementById("speed"), clock: document.getElementById("clock") };
  let playing = true, clock = 0, last = null;
  function showFrame(t) {
    const T = current.entry.frames;
    t = Math.max(0, Math.min(T - 1, Math.floor(t)));
    viewer.frame = t;
    poseBody(current, t);
    ui.scrub.value = String(t);
    ui.clock.textContent = (t / current.entry.fps).toFixed(2) + " / " + ((T - 1) / current.entry.fps).toFixed(2) + " s";
    draw();
  }
  function setPlaying(value) { playing = value; ui.play.textContent = playing ? "pause" : "play"; last = null; }
  async function select(name) {
    const entry = DATA.motions.find((m) => m.name === name);
    if (!entry) throw new Error("no motion named " + name);
    current = await sceneOf(entry);
    viewer.motion = name;
    viewer.frameCount = entry.frames;
    ui.motion.value = name;
    ui.scrub.max = String(entry.frames - 1);
    frameCamera(entry);
    clock = 0;
    showFrame(0);
  }
  function tick(now) {
    if (current && playing) {
      if (last !== null) clock += (now - last) / 1000 * Number(ui.speed.value);
      last = now;
      const frame = Math.floor(clock * current.entry.fps) % current.entry.frames;
      if (frame !== viewer.frame) showFrame(frame);
    }
    requestAnimationFrame(tick);
  }
  for (const entry of DATA.motions) {
    const option = document.createElement("option");
    option.value = option.textContent = entry.name;
    ui.motion.appendChild(option);
  }
  ui.motion.addEventListener("change", () => select(ui.motion.value).catch(fail));
  ui.play.addEventListener("click", () => setPlaying(!playing));
  ui.scrub.addEventListener("input", () => { setPlaying(false); clock = Number(ui.scrub.value) / current.entry.fps; showFrame(Number(ui.scrub.value)); });
  window.addEventListener("keydown", (e) => { if (e.code === "Space" && e.target.tagName !== "SELECT") { e.preventDefault(); setPlaying(!playing); } });
  let drag = null;
  canvas.addEventListener("mousedown", (e) => { drag = [e.clientX, e.clientY]; canvas.style.cursor = "grabbing"; });
  window.addEventListener("mouseup", () => { drag = null; canvas.style.cursor = "grab"; });
  window.addEventListener("mousemove", (e) => {
    if (!drag) return;
    camera.yaw -= (e.clientX - drag[0]) * 0.008;
    camera.pitch = Math.max(-0.1, Math.min(1.5, camera.pitch + (e.clientY - drag[1]) * 0.008));
    drag = [e.clientX, e.clientY];
    draw();
  });
  canvas.addEventListener("wheel", (e) => { e.preventDefault(); camera.distance = Math.max(0.3, Math.min(100, camera.distance * Math.exp(e.deltaY * 0.001))); draw(); }, { passive: false });
  window.addEventListener("resize", draw);

  // Hooks for scripts and tests: setFrame pauses and draws frame i at once.
  viewer.motions = DATA.motions.map((m) => m.name);
  viewer.setFrame = (i) => { setPlaying(false); clock = i / current.entry.fps; showFrame(i); return viewer.frame; };
  viewer.select = (name) => select(name).then(() => name);
  viewer.play = () => setPlaying(true);
  viewer.pause = () => setPlaying(false);
  viewer.setCamera = (yaw, pitch, distance) => { camera.yaw = yaw; camera.pitch = pitch; if (distance) camera.distance = distance; draw(); };
  // (V, 3) positions of frame i as the page decoded them, flattened.
  viewer.framePositions = (i) => { poseBody(current, i); const p = Array.from(current.positions); poseBody(current, viewer.frame); return p; };

  select(DATA.motions[0].name).then(() => { viewer.ready = true; requestAnimationFrame(tick); }).catch(fail);
})();
</script>
</body>
</html>
"""
