// hoflow motion viewer: plain script over the vendored three.js bundle (global THREE).
// Reads the JSON payload in the script element #hoflow-data, written by hoflow/viz/html.py:
//   hand vertices: uint16 quantised over the sample's bounding box, delta-coded over frames,
//   zigzag codes split into low / high byte planes, gzip, base64; contact: packbits (MSB first) of (N,V) flags; object: canonical float32 mesh
//   + per-frame column-major 4x4 world-from-object poses.
// Test hooks: ?t=SECONDS or #t=SECONDS (start paused there), ?sample=K, window.hoflowSeek(t),
// window.hoflowReady = true once the first frame is drawn; a status line goes to #status and
// the console ("hoflow-status: ok ...").
(function () {
  "use strict";
  const statusEl = document.getElementById("status");
  function setStatus(text, isError) {
    statusEl.textContent = text.split(" check=")[0];  // the decode check is for the console
    statusEl.className = isError ? "error" : "ok";
    if (isError) console.error("hoflow-status: " + text); else console.log("hoflow-status: " + text);
  }
  window.addEventListener("error", (e) => setStatus("error: " + e.message, true));
  window.addEventListener("unhandledrejection", (e) => setStatus("error: " + (e.reason && e.reason.message || e.reason), true));

  // ------------------------------------------------------------------ decoding
  function b64bytes(b64) {
    const s = atob(b64), out = new Uint8Array(s.length);
    for (let i = 0; i < s.length; i++) out[i] = s.charCodeAt(i);
    return out;
  }
  async function gunzip(b64) {
    const stream = new Blob([b64bytes(b64)]).stream().pipeThrough(new DecompressionStream("gzip"));
    return await new Response(stream).arrayBuffer();
  }
  async function decodeHand(h, sample) {
    const n = sample.n, k = h.nv * 3;
    const planes = new Uint8Array(await gunzip(h.verts)), m = planes.length / 2;
    const q = new Uint16Array(m);
    for (let i = 0; i < m; i++) {              // zigzag code -> signed delta
      const u = planes[i] | (planes[m + i] << 8);
      q[i] = (u >>> 1) ^ -(u & 1);
    }
    for (let f = 1; f < n; f++) {              // undo the frame-to-frame delta (mod 2^16)
      const a = f * k, b = a - k;
      for (let i = 0; i < k; i++) q[a + i] = (q[a + i] + q[b + i]) & 0xffff;
    }
    const pos = new Float32Array(q.length), lo = sample.lo, sc = sample.scale;
    for (let i = 0; i < q.length; i++) { const c = i % 3; pos[i] = lo[c] + q[i] * sc[c]; }
    return {
      side: h.side, nv: h.nv, positions: pos, color: h.color,
      faces: new Uint32Array(await gunzip(h.faces)),
      contact: new Uint8Array(await gunzip(h.contact)),
    };
  }
  async function decodeSample(s) {
    const hands = [];
    for (const h of s.hands) hands.push(await decodeHand(h, s));
    return {
      meta: s, hands,
      objVerts: new Float32Array(await gunzip(s.object.verts)),
      objFaces: new Uint32Array(await gunzip(s.object.faces)),
      objPose: new Float32Array(await gunzip(s.object.pose)),
    };
  }

  // ------------------------------------------------------------------ scene
  const SKIN = new THREE.Color(0xe8b796), CONTACT = new THREE.Color(0xe3262b);
  const UP = { x: [1, 0, 0], y: [0, 1, 0], z: [0, 0, 1] };
  // two horizontal axes per up axis (right-handed with up)
  const HORIZ = { x: [[0, 1, 0], [0, 0, 1]], y: [[0, 0, 1], [1, 0, 0]], z: [[1, 0, 0], [0, 1, 0]] };
  const v3 = (a) => new THREE.Vector3(a[0], a[1], a[2]);

  function buildSample(d, scene) {
    const group = new THREE.Group();
    const objGeom = new THREE.BufferGeometry();
    objGeom.setAttribute("position", new THREE.BufferAttribute(d.objVerts, 3));
    objGeom.setIndex(new THREE.BufferAttribute(d.objFaces, 1));
    objGeom.computeVertexNormals();
    const obj = new THREE.Mesh(objGeom, new THREE.MeshStandardMaterial(
      { color: 0x7fa6cf, roughness: 0.55, metalness: 0.05, side: THREE.DoubleSide }));
    obj.matrixAutoUpdate = false; obj.castShadow = true; obj.receiveShadow = true;
    group.add(obj);
    const hands = d.hands.map((h) => {
      const g = new THREE.BufferGeometry();
      const pos = new Float32Array(h.nv * 3), col = new Float32Array(h.nv * 3);
      g.setAttribute("position", new THREE.BufferAttribute(pos, 3));
      g.setAttribute("color", new THREE.BufferAttribute(col, 3));
      g.setIndex(new THREE.BufferAttribute(h.faces, 1));
      const m = new THREE.Mesh(g, new THREE.MeshStandardMaterial(
        { vertexColors: true, roughness: 0.7, metalness: 0.0, side: THREE.DoubleSide }));
      m.castShadow = true; m.receiveShadow = true; m.frustumCulled = false;
      group.add(m);
      // each hand its own base colour (payload "color", e.g. the left hand green)
      const base = h.color ? new THREE.Color(h.color) : SKIN;
      return { data: h, mesh: m, frame: -1, contactOn: null, base };
    });
    scene.add(group);
    return { d, group, obj, hands, frame: -1 };
  }

  // Pose at fractional frame ft = t * fps: hand vertices blend linearly between frames f and
  // f+1, the object pose by slerp / lerp of its rotation / translation (stays rigid); contact
  // colours come from the nearest frame. Paused on an exact frame, it shows that frame as is.
  const _pa = new THREE.Vector3(), _pb = new THREE.Vector3(), _qa = new THREE.Quaternion(),
    _qb = new THREE.Quaternion(), _sa = new THREE.Vector3(), _ma = new THREE.Matrix4(),
    _mb = new THREE.Matrix4();
  function showFrame(s, ft, contactOn) {
    const n = s.d.meta.n;
    ft = Math.max(0, Math.min(n - 1, ft));
    const f = Math.floor(ft), a = ft - f, g1 = Math.min(n - 1, f + 1);
    const near = a < 0.5 ? f : g1, key = ft;
    if (s.frame !== key) {
      if (a < 1e-6) s.obj.matrix.fromArray(s.d.objPose, 16 * f);
      else {
        _ma.fromArray(s.d.objPose, 16 * f).decompose(_pa, _qa, _sa);
        _mb.fromArray(s.d.objPose, 16 * g1).decompose(_pb, _qb, _sa);
        s.obj.matrix.compose(_pa.lerp(_pb, a), _qa.slerp(_qb, a), _sa.set(1, 1, 1));
      }
      s.obj.matrixWorldNeedsUpdate = true;
      s.frame = key;
    }
    for (const h of s.hands) {
      if (h.frame === key && h.contactOn === contactOn) continue;
      const nv = h.data.nv, g = h.mesh.geometry, P = h.data.positions;
      const pos = g.attributes.position.array, o0 = f * nv * 3, o1 = g1 * nv * 3;
      if (a < 1e-6) pos.set(P.subarray(o0, o0 + nv * 3));
      else for (let i = 0; i < nv * 3; i++) pos[i] = P[o0 + i] + a * (P[o1 + i] - P[o0 + i]);
      const col = g.attributes.color.array, bits = h.data.contact;
      for (let i = 0; i < nv; i++) {
        const j = near * nv + i;
        const c = contactOn && ((bits[j >> 3] >> (7 - (j & 7))) & 1) ? CONTACT : h.base;
        col[3 * i] = c.r; col[3 * i + 1] = c.g; col[3 * i + 2] = c.b;
      }
      g.attributes.position.needsUpdate = true; g.attributes.color.needsUpdate = true;
      g.computeVertexNormals();
      h.frame = key; h.contactOn = contactOn;
    }
  }

  async function main() {
    const payload = JSON.parse(document.getElementById("hoflow-data").textContent);
    const decoded = [];
    for (const s of payload.samples) decoded.push(await decodeSample(s));
    const up = payload.samples[0].up;
    const upV = v3(UP[up]), h1 = v3(HORIZ[up][0]), h2 = v3(HORIZ[up][1]);

    const canvas = document.getElementById("view");
    const renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
    renderer.setPixelRatio(window.devicePixelRatio || 1);
    renderer.shadowMap.enabled = true;
    renderer.shadowMap.type = THREE.PCFShadowMap;
    const scene = new THREE.Scene();
    scene.background = new THREE.Color(0xeef1f5);
    const samples = decoded.map((d) => buildSample(d, scene));

    // Layout: samples sit side by side along h1 (or one at a time), each centred on its box.
    // The camera frames the interaction (object + touching hands: meta.focus); the ground
    // goes under everything (meta.bounds) so the approach never sinks below it.
    let radius = 0.05, groundLevel = Infinity;
    const centres = samples.map((s) => {
      const m = s.d.meta, lo = v3(m.focus[0]), hi = v3(m.focus[1]);
      radius = Math.max(radius, hi.clone().sub(lo).length() / 2);
      groundLevel = Math.min(groundLevel, v3(m.bounds[0]).dot(upV));
      return lo.clone().add(hi).multiplyScalar(0.5);
    });
    const spacing = 2.2 * radius;
    function layout(all, sel) {
      samples.forEach((s, k) => {
        const c = centres[k];
        // move only horizontally: heights stay comparable with the shared ground plane
        const off = h1.clone().multiplyScalar(-c.dot(h1) + (all ? (k - (samples.length - 1) / 2) * spacing : 0))
          .add(h2.clone().multiplyScalar(-c.dot(h2)));
        s.group.position.copy(off);
        s.group.visible = all || k === sel;
      });
    }
    const centreUp = upV.clone().multiplyScalar(centres.reduce((a, c) => a + c.dot(upV), 0) / centres.length);

    // ground plane a hair below the lowest point of every sample, with a grid
    let fullRadius = radius;
    samples.forEach((s) => { const b = s.d.meta.bounds; fullRadius = Math.max(fullRadius, v3(b[1]).sub(v3(b[0])).length() / 2); });
    const groundSize = Math.ceil(4 * (fullRadius + spacing * samples.length / 2) / 0.1) * 0.1;
    const ground = new THREE.Mesh(new THREE.PlaneGeometry(groundSize, groundSize),
      new THREE.MeshStandardMaterial({ color: 0xd9dde3, roughness: 1.0,
      }));
    // 10 cm grid of thin quads (GL lines are unreliable across drivers / SwiftShader), built
    // directly from the two horizontal axes; drawn right after the ground and before the
    // meshes without depth test, so it cannot z-fight with the coplanar ground while meshes
    // (all above the ground) still cover it
    const cells = Math.round(groundSize / 0.1), half = cells * 0.05, gp = [], gi = [];
    const lineW = Math.max(0.0008, 0.003 * radius);
    for (let i = -cells / 2; i <= cells / 2; i++) {
      for (const [a, b] of [[h1, h2], [h2, h1]]) {
        const k = gp.length / 3;
        for (const [sa, sb] of [[-1, -1], [1, -1], [1, 1], [-1, 1]]) {
          const p = a.clone().multiplyScalar(i * 0.1 + sa * lineW).add(b.clone().multiplyScalar(sb * half));
          gp.push(p.x, p.y, p.z);
        }
        gi.push(k, k + 1, k + 2, k, k + 2, k + 3);
      }
    }
    const gridGeom = new THREE.BufferGeometry();
    gridGeom.setAttribute("position", new THREE.Float32BufferAttribute(gp, 3));
    gridGeom.setIndex(gi);
    const grid = new THREE.Mesh(gridGeom, new THREE.MeshBasicMaterial(
      { color: 0xc6ccd6, depthTest: false, depthWrite: false, side: THREE.DoubleSide }));
    ground.renderOrder = -2; grid.renderOrder = -1;
    const g0 = groundLevel - 0.001;
    if (up === "y") ground.rotation.x = -Math.PI / 2;      // PlaneGeometry lies in x-y
    else if (up === "x") ground.rotation.y = Math.PI / 2;
    ground.position.copy(upV.clone().multiplyScalar(g0));
    grid.position.copy(upV.clone().multiplyScalar(g0 + 0.0005));
    ground.receiveShadow = true;
    scene.add(ground, grid);

    // lights: sky/ground hemisphere + a shadow-casting key light + a soft fill
    const hemi = new THREE.HemisphereLight(0xffffff, 0xa09688, 1.6);
    hemi.position.copy(upV);
    scene.add(hemi);
    const key = new THREE.DirectionalLight(0xffffff, 2.2);
    key.position.copy(centreUp.clone().add(upV.clone().multiplyScalar(4 * radius))
      .add(h1.clone().multiplyScalar(1.5 * radius)).add(h2.clone().multiplyScalar(-2 * radius)));
    key.target.position.copy(centreUp);
    key.castShadow = true;
    key.shadow.mapSize.set(2048, 2048);
    const sc = key.shadow.camera, ext = radius * 1.6 * Math.max(1, samples.length);
    sc.left = -ext; sc.right = ext; sc.top = ext; sc.bottom = -ext; sc.near = 0.01; sc.far = 12 * radius;
    key.shadow.bias = -0.0002;
    key.shadow.normalBias = 0.02 * radius;  // no shadow acne stripes on the flat ground
    scene.add(key, key.target);
    const fill = new THREE.DirectionalLight(0xfff4e8, 0.6);
    fill.position.copy(centreUp.clone().add(h2.clone().multiplyScalar(3 * radius)).add(h1.clone().multiplyScalar(-2 * radius)));
    scene.add(fill);

    const camera = new THREE.PerspectiveCamera(40, 1, 0.005, 100);
    camera.up.copy(upV);
    function frameCamera(all) {
      const r = all ? radius + spacing * (samples.length - 1) / 2 : radius;
      const dist = 1.05 * r / Math.sin(THREE.MathUtils.degToRad(camera.fov / 2));
      const dir = h1.clone().multiplyScalar(0.45).add(h2.clone().multiplyScalar(-1.0)).add(upV.clone().multiplyScalar(0.55)).normalize();
      camera.position.copy(centreUp.clone().add(dir.multiplyScalar(dist)));
      camera.near = dist / 100; camera.far = dist * 50; camera.updateProjectionMatrix();
      controls.target.copy(centreUp);
      controls.update();
    }
    const controls = new THREE.OrbitControls(camera, canvas);
    controls.enableDamping = false;

    // ------------------------------------------------------------------ UI
    const ui = (id) => document.getElementById(id);
    const playBtn = ui("play"), scrub = ui("scrub"), timeEl = ui("time"), speedSel = ui("speed"),
      sampleSel = ui("sample"), allBox = ui("all"), contactBox = ui("contact"), titleEl = ui("title-text"),
      subEl = ui("subtitle");
    const duration = Math.max(...payload.samples.map((s) => s.n / s.fps));
    payload.samples.forEach((s, k) => {
      const o = document.createElement("option"); o.value = k; o.textContent = `${k + 1}: ${s.title}`;
      sampleSel.appendChild(o);
    });
    if (samples.length < 2) { sampleSel.style.display = "none"; ui("all-label").style.display = "none"; }

    const params = new URLSearchParams(location.search);
    const hash = new URLSearchParams(location.hash.replace(/^#/, ""));
    const tParam = params.get("t") ?? hash.get("t");
    let sel = Math.max(0, Math.min(samples.length - 1, parseInt(params.get("sample") ?? hash.get("sample") ?? "0", 10) || 0));
    let t = 0, playing = tParam === null, speed = 1, last = null;
    if (tParam !== null) t = Math.max(0, parseFloat(tParam) || 0);
    sampleSel.value = sel;
    if ((params.get("all") ?? hash.get("all")) === "1") allBox.checked = true;

    function updateTitle() {
      const m = payload.samples[allBox.checked ? 0 : sel];
      titleEl.textContent = allBox.checked && samples.length > 1 ? payload.samples.map((s) => s.title).join("  |  ") : m.title;
      subEl.textContent = `${m.object_name} · ${m.hands.map((h) => h.side).join(" + ") || "no hand"} hand · ${m.n} frames @ ${m.fps} fps · ${payload.hand_model} hand model · contact < ${(payload.contact_threshold * 1000).toFixed(1)} mm`;
    }
    function resize() {
      const w = canvas.clientWidth, h = canvas.clientHeight;
      renderer.setSize(w, h, false); camera.aspect = w / Math.max(1, h); camera.updateProjectionMatrix();
    }
    function draw() {
      if (t > duration) t = playing ? t % duration : duration;
      for (const s of samples) showFrame(s, t * s.d.meta.fps, contactBox.checked);
      scrub.value = Math.round(1000 * t / duration);
      const f = Math.min(payload.samples[sel].n - 1, Math.floor(t * payload.samples[sel].fps + 1e-6));
      timeEl.textContent = `${t.toFixed(2)} / ${duration.toFixed(2)} s · frame ${f + 1}`;
      playBtn.textContent = playing ? "❚❚" : "▶";
      renderer.render(scene, camera);
    }
    function loop(now) {
      if (playing && last !== null) t += speed * (now - last) / 1000;
      last = now;
      draw();
      requestAnimationFrame(loop);
    }
    playBtn.onclick = () => { playing = !playing; last = null; };
    scrub.oninput = () => { playing = false; t = duration * scrub.value / 1000; draw(); };
    speedSel.onchange = () => { speed = parseFloat(speedSel.value); };
    sampleSel.onchange = () => { sel = parseInt(sampleSel.value, 10); layout(allBox.checked, sel); updateTitle(); draw(); };
    allBox.onchange = () => { layout(allBox.checked, sel); frameCamera(allBox.checked); updateTitle(); draw(); };
    contactBox.onchange = () => draw();
    window.addEventListener("keydown", (e) => {
      if (e.code === "Space") { playing = !playing; last = null; e.preventDefault(); }
      if (e.code === "ArrowRight" || e.code === "ArrowLeft") {   // step one frame
        const fps = payload.samples[sel].fps, f = Math.round(t * fps) + (e.code === "ArrowRight" ? 1 : -1);
        playing = false; t = Math.max(0, f / fps); draw(); e.preventDefault();
      }
    });
    window.addEventListener("resize", () => { resize(); draw(); });
    window.hoflowSeek = (sec) => { playing = false; t = Math.max(0, +sec); draw(); return t; };

    layout(allBox.checked, sel); resize(); frameCamera(allBox.checked); updateTitle(); draw();
    window.hoflowReady = true;
    // decode check for tests: sample 0, first hand, last frame, vertex 0 (world metres)
    const h0 = decoded[0].hands[0], lastF = decoded[0].meta.n - 1;
    const check = h0 ? Array.from(h0.positions.subarray(lastF * h0.nv * 3, lastF * h0.nv * 3 + 3)).map((x) => x.toFixed(5)).join(",") : "none";
    setStatus(`ok samples=${samples.length} frames=${payload.samples.map((s) => s.n).join(",")} t=${t.toFixed(2)} check=${check}`, false);
    requestAnimationFrame(loop);
  }
  main().catch((e) => setStatus("error: " + (e && e.message || e), true));
})();
