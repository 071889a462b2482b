// The page `ninb view` writes: the scene is inlined above as JSON.
"use strict";
(function () {
  const box = document.getElementById("message");
  if (!NinbView.webglOk()) {
    box.hidden = false;
    box.textContent = "This browser has WebGL turned off or unsupported; the 3-D view needs it.";
    return;
  }
  const scene = NinbView.decodeScene(JSON.parse(document.getElementById("ninb-scene").textContent));
  const viewer = new NinbView.Viewer(document.getElementById("viewer"));
  viewer.setScene(scene);
  window.ninbViewer = viewer;
})();
