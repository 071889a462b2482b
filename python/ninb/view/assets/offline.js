// The page `ninb view` writes: the scene is inlined above as JSON.
"use strict";
(function () {
  const started = performance.now();  // the scripts above (three.js, the viewer) parsed and run
  const box = document.getElementById("message");
  if (!NinbView.webglOk()) {
    box.hidden = false;
    box.textContent = "This browser has WebGL turned off or unsupported; the 3-D view needs it.";
    return;
  }
  const scene = NinbView.decodeScene(JSON.parse(document.getElementById("ninb-scene").textContent));
  const viewer = new NinbView.Viewer(document.getElementById("viewer"));
  viewer.setScene(scene);
  Object.assign(viewer.stats, { scriptsMs: started, sceneMs: performance.now() });  // for benches/bench_view.py
  window.ninbViewer = viewer;
})();
