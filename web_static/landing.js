// Landing page: state at a glance, polled from GET /api/v1/state with the token typed in the
// page or passed as ?token= (kept in sessionStorage only).
"use strict";
(function () {
  const $ = (id) => document.getElementById(id);
  const params = new URLSearchParams(location.search);
  let token = params.get("token") || sessionStorage.getItem("sdm-token") || "";
  $("token").value = token;
  let timer = null;

  fetch("/api/v1/health").then((r) => r.json()).then((h) => {
    if (h.scene_port) {
      $("scene-link").href = `${location.protocol}//${location.hostname}:${h.scene_port}`;
    } else {
      $("scene-link").replaceWith(document.createTextNode("3D view: not served"));
    }
  }).catch(() => {});

  const mm = (v) => (v * 1000).toFixed(3) + " mm";
  const vec = (a) => a.map((v) => (v * 1000).toFixed(2)).join(", ");

  function show(s) {
    $("mode").textContent = s.mode + (s.enabled ? " (enabled)" : "");
    $("holder").textContent = s.holder || "nobody";
    $("estop").textContent = s.estop ? "LATCHED" : "clear";
    $("estop").className = s.estop ? "bad" : "";
    $("tip_error").textContent = mm(s.tip_error_m);
    $("rcm").textContent = `${mm(s.rcm_distance_m)} (${mm(s.eps_m)})`;
    $("rcm").className = s.rcm_distance_m > s.eps_m ? "bad" : "";
    $("tip").textContent = vec(s.tip_m);
    $("cable").textContent = mm(s.cable_m);
    $("hole").textContent = String(s.hole_index);
    $("path").textContent = s.path_id ? `#${s.path_id}: ${(100 * s.path_progress).toFixed(1)} %` : "none";
    $("period").textContent = `${(s.period_mean_s * 1000).toFixed(2)} / ${(s.period_max_s * 1000).toFixed(2)} ms`;
  }

  async function poll() {
    try {
      const r = await fetch("/api/v1/state", { headers: { Authorization: `Bearer ${token}` } });
      if (r.status === 401) {
        $("conn").textContent = "wrong or missing token";
        return;
      }
      show(await r.json());
      $("conn").textContent = "live";
    } catch (e) {
      $("conn").textContent = "workstation not reachable";
    }
    timer = setTimeout(poll, 200);
  }

  $("token-form").addEventListener("submit", (ev) => {
    ev.preventDefault();
    token = $("token").value.trim();
    sessionStorage.setItem("sdm-token", token);
    if (timer) clearTimeout(timer);
    poll();
  });
  if (token) poll();
})();
