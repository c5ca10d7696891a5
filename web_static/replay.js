// Replay page of one recording (/recordings/<id>): its facts and downloads from the API, and the
// 3D scene played by viser's own client (/viser-client/?playbackPath=<the .viser download URL>).
// The token comes from ?token= or the landing page's sessionStorage (never stored elsewhere).
"use strict";
(function () {
  const $ = (id) => document.getElementById(id);
  const id = decodeURIComponent(location.pathname.split("/").filter(Boolean).pop() || "");
  const params = new URLSearchParams(location.search);
  let token = params.get("token") || sessionStorage.getItem("sdm-token") || "";
  $("rec-id").textContent = id;

  const mb = (b) => (b / 1e6).toFixed(2) + " MB";
  const withToken = (url) => `${url}?token=${encodeURIComponent(token)}`;

  async function load() {
    const r = await fetch(`/api/v1/recordings/${encodeURIComponent(id)}`, {
      headers: { Authorization: `Bearer ${token}` },
    });
    if (r.status === 401) {
      $("token-form").hidden = false;
      $("message").textContent = "Enter the API token to open this recording.";
      return;
    }
    if (!r.ok) {
      $("message").textContent = `No such recording (${r.status}).`;
      return;
    }
    sessionStorage.setItem("sdm-token", token);
    $("token-form").hidden = true;
    const rec = await r.json();
    $("rec-info").textContent =
      ` · ${rec.state} · ${rec.duration_s.toFixed(1)} s · ${rec.frames} periods · ${mb(rec.size_bytes)}` +
      (rec.gaps ? ` · ${rec.gaps} periods missed` : "");
    const dl = $("downloads");
    dl.textContent = "";
    for (const [name, url] of Object.entries(rec.downloads)) {
      const a = document.createElement("a");
      a.href = withToken(url);
      a.textContent = name;
      a.download = `${rec.id}-${name}`;
      dl.appendChild(a);
    }
    if (rec.state === "recording") {
      $("message").textContent = "Still recording: reload this page once it is stopped.";
      return;
    }
    if (!rec.files.includes("scene.viser")) {
      $("message").textContent = "This recording has no 3D scene (telemetry only).";
      return;
    }
    $("message").textContent = "";
    const scene = withToken(rec.downloads["scene.viser"]);
    const player = $("player");
    player.src = `/viser-client/?playbackPath=${encodeURIComponent(scene)}`;
    player.hidden = false;
  }

  $("token-form").addEventListener("submit", (ev) => {
    ev.preventDefault();
    token = $("token").value.trim();
    load();
  });
  load().catch((e) => { $("message").textContent = `Cannot reach the workstation: ${e}`; });
})();
