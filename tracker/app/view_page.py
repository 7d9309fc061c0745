"""The live view's one page: the MJPEG stream in an ``<img>``, the numbers polled from
``state.json`` four times a second. Plain HTML and script, no framework, nothing fetched
from elsewhere; every value goes in through ``textContent`` (never parsed as HTML)."""

PAGE = """<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>tracker live view</title>
<link rel="icon" href="data:,">
<style>
  body { margin: 0; background: #16181b; color: #e4e4e4;
         font: 14px/1.4 system-ui, sans-serif; }
  header { padding: 8px 14px; background: #23262b; display: flex; gap: 16px;
           align-items: baseline; }
  header h1 { font-size: 16px; margin: 0; }
  main { display: flex; flex-wrap: wrap; gap: 14px; padding: 14px; }
  #frame { max-width: min(100%, 1280px); height: auto; background: #000;
           min-width: 320px; min-height: 240px; }
  table { border-collapse: collapse; min-width: 300px; align-self: flex-start; }
  th { text-align: left; font-weight: normal; color: #9aa0a6; padding: 2px 12px 2px 0; }
  td { font-family: ui-monospace, monospace; padding: 2px 0; }
  .ok { color: #4cd24c; } .degraded { color: #ffbe00; }
  .ambiguous { color: #e650e6; } .lost { color: #eb3c3c; }
  #conn { color: #9aa0a6; }
</style>
</head>
<body>
<header><h1>tracker <span id="camera"></span></h1><span id="conn">connecting…</span></header>
<main>
<img id="frame" src="stream.mjpg" alt="camera image with the detection drawn">
<table>
  <tr><th>status</th><td id="status">–</td></tr>
  <tr><th>reason</th><td id="reason">–</td></tr>
  <tr><th>frame</th><td id="seq">–</td></tr>
  <tr><th>chosen by</th><td id="selected_by">–</td></tr>
  <tr><th>position (mm)</th><td id="position">–</td></tr>
  <tr><th>quaternion xyzw</th><td id="quaternion">–</td></tr>
  <tr><th>frame rate</th><td id="fps">–</td></tr>
  <tr><th>detect (ms)</th><td id="detect">–</td></tr>
  <tr><th>pipeline (ms)</th><td id="pipeline">–</td></tr>
  <tr><th>capture → sent (ms)</th><td id="latency">–</td></tr>
  <tr><th>frames by status</th><td id="counts">–</td></tr>
  <tr><th>dropped / bad</th><td id="drops">–</td></tr>
  <tr><th>view</th><td id="view">–</td></tr>
</table>
</main>
<script>
"use strict";
const $ = (id) => document.getElementById(id);
const num = (v, d) => (v === null || v === undefined) ? "–" : v.toFixed(d);
const stat = (s) => s ? `${num(s.p50, 2)} median, ${num(s.max, 2)} max` : "–";
// A small camera image is shown at least 640 px wide (scaled up, never down past the
// window): a 320×240 overlay is unreadable at its own size.
function size() {
  const img = $("frame");
  if (img.naturalWidth && !img.dataset.sized) {
    img.style.width = Math.max(640, img.naturalWidth) + "px";
    img.dataset.sized = "1";
  }
}
function show(s) {
  size();
  $("camera").textContent = s.camera;
  $("status").textContent = s.status || "–";
  $("status").className = s.status || "";
  $("reason").textContent = s.reason || "–";
  $("seq").textContent = s.seq === null ? "–" : String(s.seq);
  $("selected_by").textContent = s.selected_by || "–";
  $("position").textContent = s.position_mm
    ? `${s.frame}: ` + s.position_mm.map((v) => num(v, 1)).join(", ") : "–";
  $("quaternion").textContent = s.quaternion_xyzw
    ? s.quaternion_xyzw.map((v) => num(v, 4)).join(", ") : "–";
  $("fps").textContent = `${num(s.fps, 1)} frames/s`;
  $("detect").textContent = stat(s.detect_ms);
  $("pipeline").textContent = stat(s.pipeline_ms);
  $("latency").textContent = stat(s.latency_ms);
  $("counts").textContent = Object.entries(s.by_status).map(([k, v]) => `${k} ${v}`).join(", ");
  $("drops").textContent = `${s.drops} / ${s.bad_frames} of ${s.frames}`;
  $("view").textContent = `${num(s.view.sent_fps, 1)} images/s to ${s.view.watchers} watcher(s)`;
  $("conn").textContent = s.age_ms === null ? "no frame yet"
    : `newest frame ${num(s.age_ms, 0)} ms ago`;
}
async function poll() {
  try {
    const r = await fetch("state.json", { cache: "no-store" });
    show(await r.json());
  } catch (e) {
    $("conn").textContent = "no connection to the tracker";
  }
  setTimeout(poll, 250);
}
// The stream ends when the tracker stops or drops a stuck page: ask again.
$("frame").addEventListener("error", () => {
  setTimeout(() => { $("frame").src = "stream.mjpg?t=" + Date.now(); }, 1000);
});
poll();
</script>
</body>
</html>
"""
