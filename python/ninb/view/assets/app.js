// The page of `ninb serve`: an example client of its HTTP API (GET /v1/model, POST /v1/jobs
// with a multipart BVH upload, GET /v1/jobs/{id}); the motions are drawn by NinbView.
"use strict";
(function () {
  const $ = (id) => document.getElementById(id);
  const box = $("message");
  const say = (text, info) => { box.hidden = false; box.className = info ? "info" : ""; box.textContent = text; };
  const quiet = () => { box.hidden = true; box.textContent = ""; };
  let model = null, upload = null, viewer = null;

  function headers() {
    const key = $("api-key").value.trim();
    return key ? { Authorization: `Bearer ${key}` } : {};
  }

  async function api(path, init) {  // JSON answer, or an Error carrying the service's field and detail
    const r = await fetch(path, Object.assign({}, init, { headers: Object.assign(headers(), (init || {}).headers) }));
    let body = null;
    try { body = await r.json(); } catch (e) { body = null; }
    if (!r.ok) {
      const detail = body && body.detail ? body.detail : `HTTP ${r.status}`;
      throw new Error(`the server refused the request (${r.status}): ${detail}`);
    }
    return body;
  }

  function frames() {
    const text = $("frames").value.trim();
    if (!text) return [];
    return text.split(",").map((s) => s.trim()).filter((s) => s).map(Number);
  }

  function setFrames(list) {
    $("frames").value = list.join(",");
    if (viewer && viewer.data) viewer.setKeys(list.filter((k) => Number.isInteger(k)));
  }

  // the model's own skeleton (its joint names in order, under a chain of single-child nodes the
  // reader composes into the root, as Bandai's joint_Root), in the model's file units
  function sameRig(bvh) {
    const mine = model ? model.skeleton.joints : [], lead = bvh.joints.length - mine.length;
    if (lead < 0 || !mine.length) return false;
    for (let j = 1; j <= lead; j++) if (bvh.parents[j] !== j - 1 || bvh.parents.filter((p) => p === j - 1).length !== 1) return false;
    return mine.every((n, j) => n === bvh.joints[lead + j]);
  }

  // A BVH text as a motion in metres. The model's rig is read with the model's file scale;
  // another rig with the unit that makes its figure a person's height (NinbView.unitOf), as
  // ninb.view does, while the service infers that rig's unit itself (the upload goes with scale 1).
  function motionOf(text, name, perUnit) {
    const bvh = NinbBvh.parse(text, name);
    const raw = NinbBvh.positions(bvh, 1);
    let per = perUnit;
    if (per === undefined) per = sameRig(bvh) ? model.file_scale : NinbView.unitOf(raw, bvh.joints.length).metres;
    for (let k = 0; k < raw.length; k++) raw[k] *= per;
    return { name, fps: bvh.fps, frames: bvh.frames, joints: bvh.joints, parents: bvh.parents, pos: raw,
             modelRig: sameRig(bvh), perUnit: per };
  }

  function ghostsOf(m, keys) {  // the keyed frames of a motion, as a motion of one frame per key
    const J = m.joints.length, pos = new Float32Array(keys.length * J * 3);
    keys.forEach((k, g) => pos.set(m.pos.subarray(k * J * 3, (k + 1) * J * 3), g * J * 3));
    return Object.assign({}, m, { name: "keys", frames: keys.length, pos });
  }

  async function onFile() {
    const file = $("bvh").files[0];
    if (!file) return;
    upload = null;
    $("downloads").textContent = "";
    let m;
    try {
      m = motionOf(await file.text(), file.name);
    } catch (e) {
      say(`Could not read ${file.name}: ${e.message}`);
      return;
    }
    quiet();
    upload = { file, motion: m };
    if (!m.modelRig) say(`${file.name}: ${m.joints.length} joints, not the model's skeleton: keys on it are retargeted ` +
                         `onto the model's and the in-betweens come back on this rig (${unitName(m.perUnit)}).`, true);
    const step = keyStep(m), last = step * Math.floor((Math.min(m.frames, model.limits.max_frames) - 1) / step);
    setFrames([0, step * Math.floor(last / step / 2), last]);  // a new file: its own default keys
    viewer.setScene({ fps: m.fps, keyFrames: frames().filter((k) => k >= 0 && k < m.frames), motions: [m], ghosts: null });
    setFrames(frames());
  }

  function unitName(per) {
    const u = Object.entries(NinbView.UNITS).find(([, m]) => m === per);
    return u ? `shown with 1 unit = ${per} m (${u[0]})` : `shown at ${per} m a unit`;
  }

  // keys of a motion recorded faster than the model (120 fps CMU takes against a 30 fps model)
  // go on the model's frames: every step-th frame of the file
  function keyStep(m) {
    const r = m.fps / model.fps;
    return r > 1.5 && Math.abs(r - Math.round(r)) < 1e-3 ? Math.round(r) : 1;
  }

  function toggleKey() {
    if (!upload) { say("Open a BVH file first."); return; }
    const step = keyStep(upload.motion);
    const k = Math.min(step * Math.round(viewer.frame / step), step * Math.floor((upload.motion.frames - 1) / step));
    if (k !== viewer.frame) viewer.setFrame(k);
    const list = frames().filter((x) => x !== k);
    if (list.length === frames().length) list.push(k);
    setFrames(list.sort((a, b) => a - b));
  }

  async function inbetween() {
    if (!upload) { say("Open a BVH file first."); return; }
    const keys = frames();
    const form = new FormData();
    form.append("bvh", upload.file, upload.file.name);
    form.append("frames", keys.join(","));
    form.append("scale", String(upload.motion.modelRig ? model.file_scale : 1));
    form.append("method", $("method").value);
    form.append("n_samples", $("samples").value);
    if ($("seed").value !== "") form.append("seed", $("seed").value);
    if ($("steps").value !== "") form.append("steps", $("steps").value);
    form.append("format", "bvh");
    $("go").disabled = true;
    try {
      let job = await api("/v1/jobs", { method: "POST", body: form });
      while (job.status === "queued" || job.status === "running") {
        say(`Sampling: ${Math.round(100 * job.progress)} %`, true);
        await new Promise((r) => setTimeout(r, 250));
        job = await api(`/v1/jobs/${job.id}`);
      }
      if (job.status !== "done") throw new Error(job.error ? job.error.detail : `the job was ${job.status}`);
      show(job.result, keys);
      await api(`/v1/jobs/${job.id}`, { method: "DELETE" });
    } catch (e) {
      say(e.message);
    } finally {
      $("go").disabled = false;
    }
  }

  function show(result, keys) {
    const stem = upload.file.name.replace(/\.bvh$/i, "");
    const motions = result.bvh.map((text, i) => motionOf(text, `${result.method} ${String(i).padStart(2, "0")}`,
                                                          upload.motion.perUnit));
    viewer.setScene({ fps: motions[0].fps, keyFrames: keys, motions, ghosts: ghostsOf(upload.motion, keys) }, true);
    const links = $("downloads");
    links.textContent = "";
    result.bvh.forEach((text, i) => {
      const a = document.createElement("a");
      a.href = URL.createObjectURL(new Blob([text], { type: "text/plain" }));
      a.download = `${stem}_${result.method}_${String(i).padStart(2, "0")}.bvh`;
      a.textContent = a.download;
      links.appendChild(a);
    });
    say(`${motions.length} samples (${result.method}, ${result.steps} steps, cfg ${result.cfg}, seed ${result.seed}).`, true);
  }

  async function start() {
    if (!NinbView.webglOk()) { say("This browser has WebGL turned off or unsupported; the 3-D view needs it."); return; }
    viewer = new NinbView.Viewer(document.getElementById("viewer"));
    window.ninbViewer = viewer;
    $("bvh").addEventListener("change", onFile);
    $("key-here").addEventListener("click", toggleKey);
    $("go").addEventListener("click", inbetween);
    $("frames").addEventListener("change", () => setFrames(frames()));
    $("api-key").value = sessionStorage.getItem("ninb-api-key") || "";
    $("api-key").addEventListener("change", () => { sessionStorage.setItem("ninb-api-key", $("api-key").value); loadModel(); });
    await loadModel();
  }

  async function loadModel() {
    try {
      model = await api("/v1/model");
    } catch (e) {
      say(`${e.message} (give the API key if the server asks for one)`);
      return;
    }
    $("method").textContent = "";
    for (const m of model.methods) {
      const o = document.createElement("option");
      o.value = o.textContent = m;
      $("method").appendChild(o);
    }
    $("method").value = model.methods.includes("img") ? "img" : model.methods[0];
    $("samples").max = String(model.limits.max_samples);
    $("samples").value = String(Math.min(4, model.limits.max_samples));
    $("steps").value = String(model.limits.default_steps);
    say(`Model ${model.name} (${model.fps} fps). Open a BVH file to key it.`, true);
    document.body.dataset.ready = "1";
  }

  start();
})();
