// BVH text -> world joint positions, for the page of `ninb serve` (uploads and answers).
// Joints are the ROOT and JOINT entries (End Sites are dropped, as ninb's reader does); each
// joint's local rotation is the product of its rotation channels in the order listed (the
// BVH convention, angles in degrees), its translation the OFFSET, or the position channels
// where it has them.
"use strict";
(function (global) {
  class BvhError extends Error {}

  function tokenize(text) {
    const toks = [];
    const lines = text.split(/\r\n|\r|\n/);
    for (let i = 0; i < lines.length; i++) {
      const re = /\S+/g;
      let m;
      while ((m = re.exec(lines[i])) !== null) toks.push({ t: m[0], line: i + 1 });
    }
    return toks;
  }

  function parse(text, name) {
    const where = name || "BVH";
    const toks = tokenize(String(text));
    let i = 0;
    const fail = (msg) => {
      const tok = toks[Math.min(i, toks.length - 1)];
      throw new BvhError(`${where}: line ${tok ? tok.line : 1}: ${msg}`);
    };
    const next = () => (i < toks.length ? toks[i++].t : fail("unexpected end of file"));
    const expect = (word) => {
      const t = next();
      if (t.toUpperCase() !== word.toUpperCase()) { i--; fail(`expected ${word}, found ${JSON.stringify(t.slice(0, 40))}`); }
    };
    const num = (what) => {
      const t = next();
      const v = Number(t);
      if (!Number.isFinite(v)) { i--; fail(`expected a number (${what}), found ${JSON.stringify(t.slice(0, 40))}`); }
      return v;
    };
    const joints = [], parents = [], offsets = [], channels = [];
    function joint(parent) {
      const name = next();
      const idx = joints.length;
      joints.push(name); parents.push(parent); channels.push([]);
      expect("{");
      expect("OFFSET");
      offsets.push([num("OFFSET"), num("OFFSET"), num("OFFSET")]);
      if (toks[i] && toks[i].t.toUpperCase() === "CHANNELS") {
        i++;
        const n = num("channel count");
        if (!(Number.isInteger(n) && n >= 0 && n <= 9)) { i--; fail(`expected a channel count 0..9, found ${n}`); }
        for (let c = 0; c < n; c++) {
          const ch = next();
          if (!/^[XYZ](position|rotation)$/i.test(ch)) { i--; fail(`unknown channel ${JSON.stringify(ch.slice(0, 40))}`); }
          channels[idx].push(ch[0].toUpperCase() + ch.slice(1).toLowerCase());
        }
      }
      for (;;) {
        const t = next();
        const u = t.toUpperCase();
        if (u === "}") return;
        if (u === "JOINT") joint(idx);
        else if (u === "END") {
          expect("Site"); expect("{"); expect("OFFSET");
          num("OFFSET"); num("OFFSET"); num("OFFSET");
          expect("}");
        } else { i--; fail(`expected JOINT, End Site or }, found ${JSON.stringify(t.slice(0, 40))}`); }
      }
    }
    expect("HIERARCHY");
    expect("ROOT");
    joint(-1);
    expect("MOTION");
    expect("Frames:");
    const n = num("Frames");
    if (!(Number.isInteger(n) && n > 0)) { i--; fail(`expected a positive frame count, found ${n}`); }
    expect("Frame"); expect("Time:");
    const dt = num("Frame Time");
    if (!(dt > 0)) { i--; fail(`expected a positive frame time, found ${dt}`); }
    const width = channels.reduce((s, c) => s + c.length, 0);
    const values = new Float64Array(n * width);
    for (let k = 0; k < n * width; k++) values[k] = num(`frame ${Math.floor(k / width)}`);
    if (i < toks.length) fail(`${toks.length - i} values after the ${n} frames the header announces`);
    return { name: name || "motion", joints, parents, offsets, channels, frames: n, fps: 1 / dt, values };
  }

  // World positions (frames*joints*3, Float32Array) of a parsed BVH, lengths times `scale`.
  function positions(bvh, scale) {
    const T = global.THREE;
    const J = bvh.joints.length;
    const out = new Float32Array(bvh.frames * J * 3);
    const rot = Array.from({ length: J }, () => new T.Quaternion());
    const pos = Array.from({ length: J }, () => new T.Vector3());
    const q = new T.Quaternion(), v = new T.Vector3();
    const axes = { X: new T.Vector3(1, 0, 0), Y: new T.Vector3(0, 1, 0), Z: new T.Vector3(0, 0, 1) };
    const width = bvh.channels.reduce((s, c) => s + c.length, 0);
    for (let f = 0; f < bvh.frames; f++) {
      let c = f * width;
      for (let j = 0; j < J; j++) {
        const local = new T.Quaternion();
        const o = bvh.offsets[j];
        v.set(o[0], o[1], o[2]);
        let moved = false;
        for (const ch of bvh.channels[j]) {
          const val = bvh.values[c++];
          if (ch.endsWith("rotation")) local.multiply(q.setFromAxisAngle(axes[ch[0]], val * Math.PI / 180));
          else {
            if (!moved) { v.set(0, 0, 0); moved = true; }
            v.setComponent("XYZ".indexOf(ch[0]), val);
          }
        }
        const p = bvh.parents[j];
        if (p < 0) { rot[j].copy(local); pos[j].copy(v); }
        else {
          pos[j].copy(v).applyQuaternion(rot[p]).add(pos[p]);
          rot[j].copy(rot[p]).multiply(local);
        }
        out[(f * J + j) * 3] = pos[j].x * scale;
        out[(f * J + j) * 3 + 1] = pos[j].y * scale;
        out[(f * J + j) * 3 + 2] = pos[j].z * scale;
      }
    }
    return out;
  }

  global.NinbBvh = { parse, positions, BvhError };
})(window);
