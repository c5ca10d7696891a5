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
      // the 3D page needs the same token to control (its own port: another origin, so by URL)
      const query = token ? `/?token=${encodeURIComponent(token)}` : "/";
      $("scene-link").href = `${location.protocol}//${location.hostname}:${h.scene_port}${query}`;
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

  // Recordings: GET /api/v1/recordings, each with its replay page and downloads (?token= links).
  let lastRecordings = "";
  async function listRecordings() {
    const r = await fetch("/api/v1/recordings", { headers: { Authorization: `Bearer ${token}` } });
    if (!r.ok) return;
    const recs = await r.json();
    const key = JSON.stringify(recs.map((x) => [x.id, x.state, Math.round(x.duration_s), x.size_bytes]));
    if (key === lastRecordings) return;
    lastRecordings = key;
    const body = document.querySelector("#recording-list tbody");
    body.textContent = "";
    if (!recs.length) {
      body.innerHTML = '<tr><td colspan="6" class="muted">none yet</td></tr>';
      return;
    }
    for (const rec of recs) {
      const tr = document.createElement("tr");
      const cell = (text) => { const td = document.createElement("td"); td.textContent = text; tr.appendChild(td); return td; };
      cell(rec.id);
      cell(rec.state);
      cell(`${rec.duration_s.toFixed(1)} s`);
      cell(`${(rec.size_bytes / 1e6).toFixed(2)} MB`);
      const replay = cell("");
      if (rec.replay_url && rec.state !== "recording") {
        const a = document.createElement("a");
        a.href = rec.replay_url;
        a.textContent = "replay";
        replay.appendChild(a);
      }
      const dl = cell("");
      for (const [name, url] of Object.entries(rec.downloads)) {
        const a = document.createElement("a");
        a.href = `${url}?token=${encodeURIComponent(token)}`;
        a.textContent = name;
        a.style.marginRight = "0.6em";
        dl.appendChild(a);
      }
      body.appendChild(tr);
    }
  }

  let polls = 0;
  async function poll() {
    if (polls++ % 10 === 0) listRecordings().catch(() => {});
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
