// The 3-D motion view of ninb: skeletons, ground grid, root trajectories, foot contacts,
// keyframe ghosts, a timeline with the keys marked, playback at the motion's frame rate.
// A motion here is {name, fps, frames, joints, parents, pos: Float32Array(frames*joints*3)} in
// metres, Y up. `NinbView.decodeScene` turns the JSON scene that ninb.view writes into that.
"use strict";
(function (global) {
  const T = global.THREE;
  const COLOURS = [0x1f5fd6, 0xe8590c, 0x2b8a3e, 0x862e9c, 0x0b7285, 0xc2255c, 0x5c940d, 0x364fc7];
  const KEY_COLOUR = 0xd6336c, CONTACT_COLOUR = 0xf08c00, BG = 0xf4f4f1;
  // foot contacts as ninb.contacts finds them: a foot joint within 2 cm of its rest height
  // (its lowest 5 % of heights) and moving slower than 0.2 m/s over the ground
  const CONTACT_MARGIN = 0.02, CONTACT_SPEED = 0.2;

  // lengths in a BVH file's own units: the unit (metres per unit, as ninb.rig.units) that makes
  // the figure's height at its first frame the closest to a standing person's (ninb.view.scene)
  const UNITS = { m: 1, cm: 0.01, mm: 0.001, in: 0.0254, ft: 0.3048, dm: 0.1, cmu: 0.0254 / 0.45 };
  const FIGURE_HEIGHT = 1.6;

  function unitOf(pos, J) {
    let lo = Infinity, hi = -Infinity;
    for (let j = 0; j < J; j++) { lo = Math.min(lo, pos[j * 3 + 1]); hi = Math.max(hi, pos[j * 3 + 1]); }
    const h = hi - lo;
    if (!(h > 0 && Number.isFinite(h))) return { name: "m", metres: 1 };
    let best = "m";
    for (const u of Object.keys(UNITS)) {
      if (Math.abs(Math.log((h * UNITS[u]) / FIGURE_HEIGHT)) < Math.abs(Math.log((h * UNITS[best]) / FIGURE_HEIGHT))) best = u;
    }
    return { name: best, metres: UNITS[best] };
  }

  function decodeScene(scene) {
    const one = (m) => {
      const raw = atob(m.positions.data);
      const bytes = new Uint8Array(raw.length);
      for (let k = 0; k < raw.length; k++) bytes[k] = raw.charCodeAt(k);
      const q = new Uint16Array(bytes.buffer);
      const pos = new Float32Array(q.length);
      const o = m.positions.origin, s = m.positions.step;
      for (let k = 0; k < q.length; k++) pos[k] = o[k % 3] + q[k] * s;
      return { name: m.name, fps: m.fps, frames: m.frames, joints: m.joints, parents: m.parents, pos };
    };
    return { title: scene.title, fps: scene.fps, keyFrames: scene.key_frames || [],
             motions: scene.motions.map(one), ghosts: scene.ghosts ? one(scene.ghosts) : null };
  }

  function footJoints(m) {
    const J = m.joints.length;
    let feet = [];
    m.joints.forEach((n, j) => { if (/foot|toe|ankle/i.test(n)) feet.push(j); });
    if (!feet.length) {  // no named feet: the two lowest leaf joints at the first frame
      const leaves = [];
      for (let j = 0; j < J; j++) if (!m.parents.includes(j)) leaves.push(j);
      feet = leaves.sort((a, b) => m.pos[a * 3 + 1] - m.pos[b * 3 + 1]).slice(0, 2);
    }
    return feet;
  }

  function contacts(m) {
    const J = m.joints.length, out = [];
    for (const j of footJoints(m)) {
      const h = [];
      for (let f = 0; f < m.frames; f++) h.push(m.pos[(f * J + j) * 3 + 1]);
      const rest = h.slice().sort((a, b) => a - b)[Math.floor(0.05 * (h.length - 1))];
      const on = new Uint8Array(m.frames);
      for (let f = 0; f < m.frames; f++) {
        const a = Math.max(0, f - 1), b = Math.min(m.frames - 1, f + 1);
        const dx = m.pos[(b * J + j) * 3] - m.pos[(a * J + j) * 3];
        const dz = m.pos[(b * J + j) * 3 + 2] - m.pos[(a * J + j) * 3 + 2];
        const speed = Math.hypot(dx, dz) * m.fps / Math.max(1, b - a);
        on[f] = h[f] < rest + CONTACT_MARGIN && speed < CONTACT_SPEED ? 1 : 0;
      }
      out.push({ joint: j, on });
    }
    return out;
  }

  // a ball per joint: 2.8 cm, a third of the bone to its parent at most (fingers, toes, end joints
  // stay thin on a 55-joint rig), 7 cm on the head (a joint named head, not its top or end)
  function jointRadii(m) {
    const J = m.joints.length;
    return m.joints.map((n, j) => {
      if (/head/i.test(n) && !/top|end|nub|site/i.test(n)) return 0.07;
      const p = m.parents[j];
      if (p < 0) return 0.028;
      const len = Math.hypot(m.pos[j * 3] - m.pos[p * 3], m.pos[j * 3 + 1] - m.pos[p * 3 + 1], m.pos[j * 3 + 2] - m.pos[p * 3 + 2]);
      return Math.max(0.006, Math.min(0.028, len / 3));
    });
  }

  const UP = new T.Vector3(0, 1, 0);
  const BONE = new T.CylinderGeometry(1, 1, 1, 6, 1, true);
  const BALL = new T.SphereGeometry(1, 8, 6);
  const RING = new T.RingGeometry(0.05, 0.085, 24);  // a foot on the ground at the frame shown
  const RING_MAT = new T.MeshBasicMaterial({ color: CONTACT_COLOUR, side: T.DoubleSide });
  const KEY_DOT_MAT = new T.MeshBasicMaterial({ color: KEY_COLOUR, side: T.DoubleSide });
  // the ground grid: 1 m lines as plain line segments (three's GridHelper colours them per vertex,
  // which costs a shader program of its own: slow to compile under software WebGL)
  const GRID_MAT = new T.LineBasicMaterial({ color: 0xd0d0ca }), AXIS_MAT = new T.LineBasicMaterial({ color: 0x9a9a94 });

  function grid(extent, cx, cz, y) {
    const half = extent / 2, lines = [], axes = [];
    for (let k = -Math.floor(half); k <= Math.floor(half); k++) {  // on whole metres; x = 0 and z = 0 darker
      const to = Math.abs(cx + k) < 1e-9 ? axes : lines;
      to.push(new T.Vector3(cx + k, y, cz - half), new T.Vector3(cx + k, y, cz + half));
      const tz = Math.abs(cz + k) < 1e-9 ? axes : lines;
      tz.push(new T.Vector3(cx - half, y, cz + k), new T.Vector3(cx + half, y, cz + k));
    }
    const g = new T.Group();
    g.add(new T.LineSegments(new T.BufferGeometry().setFromPoints(lines), GRID_MAT));
    if (axes.length) g.add(new T.LineSegments(new T.BufferGeometry().setFromPoints(axes), AXIS_MAT));
    return g;
  }

  class Figure {  // one skeleton: two instanced meshes (bones, joints), posed from a frame of positions
    constructor(group, m, colour, opacity) {
      this.m = m;
      this.group = new T.Group();
      this.mat = new T.MeshLambertMaterial({ color: colour, transparent: opacity < 1, opacity, depthWrite: opacity >= 1 });
      this.boneJoints = [];
      for (let j = 0; j < m.joints.length; j++) if (m.parents[j] >= 0) this.boneJoints.push(j);
      this.radius = jointRadii(m);
      this.bones = new T.InstancedMesh(BONE, this.mat, Math.max(1, this.boneJoints.length));
      this.balls = new T.InstancedMesh(BALL, this.mat, m.joints.length);
      for (const mesh of [this.bones, this.balls]) {
        mesh.frustumCulled = false;  // the instances are far from the geometry's own bounds
        this.group.add(mesh);
      }
      this.at = m.joints.map(() => new T.Vector3());
      group.add(this.group);
    }

    pose(f, offset) {
      const m = this.m, J = m.joints.length, base = Math.min(f, m.frames - 1) * J * 3;
      const d = new T.Vector3(), mat = new T.Matrix4(), q = new T.Quaternion(), s = new T.Vector3(), c = new T.Vector3();
      for (let j = 0; j < J; j++) {
        this.at[j].set(m.pos[base + j * 3] + offset.x, m.pos[base + j * 3 + 1], m.pos[base + j * 3 + 2] + offset.z);
        const r = this.radius[j];
        this.balls.setMatrixAt(j, mat.compose(this.at[j], q.set(0, 0, 0, 1), s.set(r, r, r)));
      }
      this.boneJoints.forEach((j, k) => {
        const a = this.at[m.parents[j]], b = this.at[j];
        d.subVectors(b, a);
        const len = d.length();
        if (len > 1e-9) q.setFromUnitVectors(UP, d.divideScalar(len)); else q.set(0, 0, 0, 1);
        this.bones.setMatrixAt(k, mat.compose(c.addVectors(a, b).multiplyScalar(0.5), q, s.set(0.018, Math.max(len, 1e-6), 0.018)));
      });
      this.balls.instanceMatrix.needsUpdate = true;
      this.bones.instanceMatrix.needsUpdate = true;
    }
  }

  class Viewer {
    constructor(root, opts) {
      this.root = root;
      this.opts = opts || {};
      this.canvasBox = root.querySelector(".nv-canvas");
      this.renderer = new T.WebGLRenderer({ antialias: (global.devicePixelRatio || 1) < 2, });
      this.renderer.setPixelRatio(global.devicePixelRatio || 1);
      this.canvasBox.appendChild(this.renderer.domElement);
      this.scene3 = new T.Scene();
      this.scene3.background = new T.Color(BG);
      this.scene3.add(new T.AmbientLight(0xffffff, 0.62));
      const sun = new T.DirectionalLight(0xffffff, 0.55);
      sun.position.set(3, 8, 5);
      this.scene3.add(sun);
      this.camera = new T.PerspectiveCamera(40, 1, 0.05, 500);
      this.controls = new T.OrbitControls(this.camera, this.renderer.domElement);
      this.controls.addEventListener("change", () => this.request());
      this.content = new T.Group();
      this.scene3.add(this.content);
      this.frame = 0; this.playing = false; this.overlay = false;
      this.stats = { firstDrawMs: null, renders: 0, advanced: 0, played: [] };
      this.slider = root.querySelector(".nv-scrub");
      this.label = root.querySelector(".nv-label");
      this.marks = root.querySelector(".nv-marks");
      this.playBtn = root.querySelector(".nv-play");
      this.layoutBtn = root.querySelector(".nv-layout");
      this.legend = root.querySelector(".nv-legend");
      this.slider.addEventListener("input", () => { this.pause(); this.setFrame(Number(this.slider.value)); });
      this.playBtn.addEventListener("click", () => (this.playing ? this.pause() : this.play()));
      this.layoutBtn.addEventListener("click", () => { this.overlay = !this.overlay; this.build(true); });
      global.addEventListener("resize", () => this.resize());
      global.addEventListener("keydown", (e) => {
        if (e.target && /INPUT|SELECT|TEXTAREA/.test(e.target.tagName) && e.target !== this.slider) return;
        if (e.key === " ") { e.preventDefault(); this.playing ? this.pause() : this.play(); }
        else if (e.key === "ArrowRight") { this.pause(); this.setFrame(this.frame + 1); }
        else if (e.key === "ArrowLeft") { this.pause(); this.setFrame(this.frame - 1); }
      });
      this.data = null;
      this.resize();
      const loop = (now) => { this.tick(now); global.requestAnimationFrame(loop); };
      global.requestAnimationFrame(loop);
    }

    setScene(data, keepCamera) {
      this.data = data;
      this.hidden = new Set();
      this.frames = Math.max(1, ...data.motions.map((m) => m.frames));
      this.fps = data.fps || (data.motions[0] && data.motions[0].fps) || 30;
      this.contacts = data.motions.map(contacts);
      this.slider.max = String(this.frames - 1);
      this.frame = Math.min(this.frame, this.frames - 1);
      this.build(keepCamera);
      this.buildLegend();
      this.setKeys(data.keyFrames);
    }

    setKeys(frames) {  // the keyframe marks of the timeline
      this.data.keyFrames = frames.slice();
      this.marks.textContent = "";
      for (const k of frames) {
        const tick = document.createElement("span");
        tick.className = "nv-mark";
        tick.title = `key at frame ${k}`;
        tick.style.left = `${(100 * k) / Math.max(1, this.frames - 1)}%`;
        tick.addEventListener("click", () => { this.pause(); this.setFrame(k); });
        this.marks.appendChild(tick);
      }
      this.request();
    }

    lanes() {  // side by side: each motion moved across the first one's direction of travel
      const ms = this.data.motions, offs = ms.map(() => new T.Vector3());
      if (this.overlay || ms.length < 2) return offs;
      const m = ms[0], J = m.joints.length, last = (m.frames - 1) * J * 3;
      let dx = m.pos[last] - m.pos[0], dz = m.pos[last + 2] - m.pos[2];
      const len = Math.hypot(dx, dz);
      if (len < 0.5) { dx = 0; dz = 1; } else { dx /= len; dz /= len; }
      let width = 0;
      for (const mm of ms) {  // the widest extent of a motion across the travel direction
        let lo = Infinity, hi = -Infinity;
        for (let k = 0; k < mm.pos.length; k += 3) {
          const across = -mm.pos[k] * dz + mm.pos[k + 2] * dx;
          lo = Math.min(lo, across); hi = Math.max(hi, across);
        }
        width = Math.max(width, hi - lo);
      }
      const gap = width + 0.6;
      return offs.map((o, i) => o.set(dz * gap * i, 0, -dx * gap * i));
    }

    build(keepCamera) {
      const d = this.data;
      while (this.content.children.length) this.content.remove(this.content.children[0]);
      this.offsets = this.lanes();
      let ground = Infinity;
      const box = new T.Box3();
      for (const m of d.motions) for (let k = 1; k < m.pos.length; k += 3) ground = Math.min(ground, m.pos[k]);
      if (!Number.isFinite(ground)) ground = 0;
      this.ground = ground;
      this.figures = d.motions.map((m, i) => new Figure(this.content, m, COLOURS[i % COLOURS.length], 1));
      this.ghosts = [];
      this.footMarks = [];
      d.motions.forEach((m, i) => {
        const off = this.offsets[i], J = m.joints.length, colour = COLOURS[i % COLOURS.length];
        const path = [];
        let top = ground;  // the highest joint of the motion, for the camera's fit
        for (let k = 1; k < m.pos.length; k += 3) top = Math.max(top, m.pos[k]);
        for (let f = 0; f < m.frames; f++) {
          const p = new T.Vector3(m.pos[f * J * 3] + off.x, ground + 0.004, m.pos[f * J * 3 + 2] + off.z);
          path.push(p);
          box.expandByPoint(p);
          box.expandByPoint(new T.Vector3(p.x, top, p.z));
        }
        const line = new T.Line(new T.BufferGeometry().setFromPoints(path), new T.LineBasicMaterial({ color: colour }));
        line.userData.motion = i;
        this.content.add(line);
        const prints = [];  // every contact frame's foot position, as dots on the ground
        for (const c of this.contacts[i]) for (let f = 0; f < m.frames; f++) if (c.on[f]) {
          prints.push(new T.Vector3(m.pos[(f * J + c.joint) * 3] + off.x, ground + 0.006, m.pos[(f * J + c.joint) * 3 + 2] + off.z));
        }
        const dots = new T.Points(new T.BufferGeometry().setFromPoints(prints),
                                  new T.PointsMaterial({ color: CONTACT_COLOUR, size: 0.035, transparent: true, opacity: 0.45 }));
        dots.userData.motion = i;
        this.content.add(dots);
        const now = this.contacts[i].map(() => {
          const ring = new T.Mesh(RING, RING_MAT);
          ring.rotation.x = -Math.PI / 2;
          ring.userData.motion = i;
          this.content.add(ring);
          return ring;
        });
        this.footMarks.push(now);
        if (d.ghosts) {
          d.keyFrames.forEach((k, g) => {
            if (g >= d.ghosts.frames) return;
            const G = d.ghosts.joints.length, seg = [];  // a ghost is drawn as lines: cheap to fill, see-through
            for (let j = 0; j < G; j++) {
              const p = d.ghosts.parents[j];
              if (p < 0) continue;
              for (const q of [p, j]) seg.push(new T.Vector3(d.ghosts.pos[(g * G + q) * 3] + off.x,
                                                             d.ghosts.pos[(g * G + q) * 3 + 1], d.ghosts.pos[(g * G + q) * 3 + 2] + off.z));
            }
            const mat = new T.LineBasicMaterial({ color: KEY_COLOUR, transparent: true, opacity: 0.45 });
            const ghost = new T.LineSegments(new T.BufferGeometry().setFromPoints(seg), mat);
            ghost.userData.motion = i;
            this.content.add(ghost);
            this.ghosts.push({ key: k, mat });
            const jp = g * d.ghosts.joints.length * 3;
            const dot = new T.Mesh(BALL, KEY_DOT_MAT);
            dot.scale.set(0.04, 0.01, 0.04);
            dot.position.set(d.ghosts.pos[jp] + off.x, ground + 0.01, d.ghosts.pos[jp + 2] + off.z);
            dot.userData.motion = i;
            this.content.add(dot);
          });
        }
      });
      const size = box.getSize(new T.Vector3()), centre = box.getCenter(new T.Vector3());
      const extent = Math.ceil(Math.max(size.x, size.z) + 4);
      this.content.add(grid(extent, Math.round(centre.x), Math.round(centre.z), ground));
      if (!keepCamera) {
        // the box's bounding sphere fits the narrower of the two fields of view
        const radius = Math.max(0.9, 0.5 * size.length());
        const half = Math.min(T.Math.degToRad(this.camera.fov) / 2,
                              Math.atan(Math.tan(T.Math.degToRad(this.camera.fov) / 2) * this.camera.aspect));
        const dist = (1.05 * radius) / Math.sin(half), dir = new T.Vector3(1.1, 0.65, 1.3).normalize();
        this.controls.target.set(centre.x, ground + size.y / 2, centre.z);
        this.camera.position.copy(this.controls.target).addScaledVector(dir, dist);
        this.controls.update();
      }
      this.layoutBtn.textContent = this.overlay ? "Side by side" : "Overlay";
      this.applyHidden();
      this.setFrame(this.frame);
    }

    buildLegend() {
      this.legend.textContent = "";
      this.data.motions.forEach((m, i) => {
        const lab = document.createElement("label");
        const box = document.createElement("input");
        box.type = "checkbox"; box.checked = true;
        box.addEventListener("change", () => { box.checked ? this.hidden.delete(i) : this.hidden.add(i); this.applyHidden(); });
        const sw = document.createElement("span");
        sw.className = "nv-swatch";
        sw.style.background = "#" + COLOURS[i % COLOURS.length].toString(16).padStart(6, "0");
        lab.append(box, sw, document.createTextNode(m.name));
        this.legend.appendChild(lab);
      });
    }

    applyHidden() {
      this.content.children.forEach((o) => {
        if (o.userData.motion !== undefined) o.visible = !this.hidden.has(o.userData.motion);
      });
      this.figures.forEach((f, i) => (f.group.visible = !this.hidden.has(i)));
      this.request();
    }

    setFrame(f) {
      if (!this.data) return;
      const n = this.frames;
      this.frame = ((Math.round(f) % n) + n) % n;
      this.figures.forEach((fig, i) => fig.pose(this.frame, this.offsets[i]));
      this.footMarks.forEach((rings, i) => {
        const m = this.data.motions[i], J = m.joints.length, t = Math.min(this.frame, m.frames - 1);
        rings.forEach((ring, c) => {
          const { joint, on } = this.contacts[i][c];
          ring.visible = !this.hidden.has(i) && on[t] === 1;
          ring.position.set(m.pos[(t * J + joint) * 3] + this.offsets[i].x, this.ground + 0.008,
                            m.pos[(t * J + joint) * 3 + 2] + this.offsets[i].z);
        });
      });
      const atKey = this.data.keyFrames.includes(this.frame);
      this.ghosts.forEach((g) => (g.mat.opacity = g.key === this.frame ? 1 : 0.45));
      this.slider.value = String(this.frame);
      this.label.textContent = `frame ${this.frame} / ${n - 1} · ${(Math.abs(this.fps - Math.round(this.fps)) < 0.01 ? Math.round(this.fps) : this.fps.toFixed(2))} fps` +
        (atKey ? " · key" : "");
      if (this.opts.onFrame) this.opts.onFrame(this.frame);
      this.request();
    }

    play() {
      if (!this.data) return;
      this.playing = true;
      this.playStart = null;
      this.playBtn.textContent = "Pause";
    }

    pause() {
      this.playing = false;
      this.playBtn.textContent = "Play";
    }

    request() { this.dirty = true; }

    resize() {
      const w = this.canvasBox.clientWidth || 640, h = this.canvasBox.clientHeight || 420;
      this.renderer.setSize(w, h);
      this.camera.aspect = w / h;
      this.camera.updateProjectionMatrix();
      this.request();
    }

    tick(now) {
      if (this.playing && this.data) {  // the frame shown is the one due at `now`: playback keeps to the fps
        if (this.playStart === null) { this.playStart = now; this.playFrom = this.frame; }
        const n = this.frames, due = this.playFrom + Math.floor(((now - this.playStart) * this.fps) / 1000);
        if (((due % n) + n) % n !== this.frame) { this.setFrame(due); this.stats.advanced += 1; }
        this.stats.played.push([now, due]);  // when each frame was put up (unwrapped frame index)
        if (this.stats.played.length > 1000) this.stats.played.shift();
      }
      if (!this.dirty || !this.data) return;
      this.dirty = false;
      this.renderer.render(this.scene3, this.camera);
      this.stats.renders += 1;
      if (this.stats.firstDrawMs === null) this.stats.firstDrawMs = performance.now();
    }
  }

  function webglOk() {
    try {
      const c = document.createElement("canvas");
      return !!(global.WebGLRenderingContext && (c.getContext("webgl") || c.getContext("experimental-webgl")));
    } catch (e) { return false; }
  }

  global.NinbView = { Viewer, decodeScene, contacts, unitOf, webglOk, UNITS, COLOURS, BG };
})(window);
