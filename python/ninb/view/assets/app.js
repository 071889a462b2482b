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

  function motionOf(text, name) {
    const bvh = NinbBvh.parse(text, name);
    const scale = model ? model.file_scale : 1;
    return { name, fps: bvh.fps, frames: bvh.frames, joints: bvh.joints, parents: bvh.parents,
             pos: NinbBvh.positions(bvh, scale) };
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
    if (!frames().length) setFrames([0, Math.floor((m.frames - 1) / 2), m.frames - 1]);
    viewer.setScene({ fps: m.fps, keyFrames: frames().filter((k) => k >= 0 && k < m.frames), motions: [m], ghosts: null });
    setFrames(frames());
  }

  function toggleKey() {
    if (!upload) { say("Open a BVH file first."); return; }
    const k = viewer.frame, list = frames().filter((x) => x !== k);
    if (list.length === frames().length) list.push(k);
    setFrames(list.sort((a, b) => a - b));
  }

  async function inbetween() {
    if (!upload) { say("Open a BVH file first."); return; }
    const keys = frames();
    const form = new FormData();
    form.append("bvh", upload.file, upload.file.name);
    form.append("frames", keys.join(","));
    form.append("scale", String(model.file_scale));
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
    const motions = result.bvh.map((text, i) => motionOf(text, `${result.method} ${String(i).padStart(2, "0")}`));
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
