// The workstation's access script, inlined first in the 3D page by the front server
// (workstation/scene/front.py), before viser's own client runs.
//  1. The token: from ?token= (then kept in this tab's sessionStorage and taken out of the
//     address bar and the history), else from sessionStorage. Without it the page is view-only:
//     the server decides, from what the page's websocket carries.
//  2. viser's client opens its websocket in a Web Worker and tells it the URL as
//     worker.postMessage({type: "set_server", server}); that URL gets this page's random session
//     id and the token (the front checks and strips them before viser sees the request).
//  3. A heartbeat of the page's own, every 100 ms, on /sdm/heartbeat: while this page holds
//     control with motion enabled, the control loop disables motion when none arrived for 0.5 s
//     (a cut cable, a closed laptop, a hidden or frozen tab). A websocket ping would not do: the
//     browser answers those for a frozen tab. The beats come from a small worker of ours, so that
//     a frame that holds the page's main thread for a while (software WebGL rendering) does
//     not stop motion; the worker beats only while the main thread showed life within
//     MAIN_STALL_MS (a hung page stops motion too), and stops at once when the page is hidden,
//     frozen or left.
//  4. Jog: while the deadman is held (Space, or a gamepad's shoulder button / trigger), the keys
//     D/A (or →/←) right/left, E/Q up/down, W/S (or ↑/↓) forward/back into the view, or the
//     gamepad's sticks, send {"jog": [right, up, forward]} on the heartbeat channel every
//     JOG_SEND_MS; releasing the deadman, the keys, or hiding the page sends zero at once. The
//     server moves the target at a rate in this page's camera frame, only for the holder's page
//     (workstation/scene/jog.py). Keys pressed without the deadman go to viser as usual.
(() => {
  const TOKEN_KEY = "sdm-workstation-token";
  const HEARTBEAT_MS = 100;
  const MAIN_STALL_MS = 5000;
  const JOG_SEND_MS = 50;
  const DEADZONE = 0.15;
  const here = new URL(window.location.href);
  let token = here.searchParams.get("token");
  if (token !== null) {
    sessionStorage.setItem(TOKEN_KEY, token);
    here.searchParams.delete("token");
    history.replaceState(history.state, "", here.pathname + here.search + here.hash);
  } else {
    token = sessionStorage.getItem(TOKEN_KEY);
  }
  const bytes = new Uint8Array(16);
  crypto.getRandomValues(bytes);
  const session = Array.from(bytes, (b) => b.toString(16).padStart(2, "0")).join("");
  window.__sdmSession = session;

  const post = Worker.prototype.postMessage;
  Worker.prototype.postMessage = function (message, ...rest) {
    if (message && message.type === "set_server" && typeof message.server === "string") {
      const url = new URL(message.server);
      url.searchParams.set("sdm_session", session);
      if (token) url.searchParams.set("sdm_token", token);
      message = Object.assign({}, message, { server: url.toString() });
    }
    return post.call(this, message, ...rest);
  };

  const scheme = window.location.protocol === "https:" ? "wss:" : "ws:";
  const url = `${scheme}//${window.location.host}/sdm/heartbeat?session=${session}`;
  const channel = `sdm-main-${session}`;
  const beater = `
    const url = ${JSON.stringify(url)};
    let socket = null;
    let mainAt = performance.now();
    new BroadcastChannel(${JSON.stringify(channel)}).onmessage = (e) => {
      if (typeof e.data === "object" && e.data !== null) {
        if (socket !== null && socket.readyState === WebSocket.OPEN) socket.send(JSON.stringify(e.data));
        return;
      }
      mainAt = e.data === "off" ? -Infinity : performance.now();
    };
    const open = () => {
      socket = new WebSocket(url);
      socket.onclose = () => { socket = null; setTimeout(open, 500); };
    };
    open();
    setInterval(() => {
      const alive = performance.now() - mainAt < ${MAIN_STALL_MS};
      if (alive && socket !== null && socket.readyState === WebSocket.OPEN) socket.send("1");
    }, ${HEARTBEAT_MS});
  `;
  new Worker(URL.createObjectURL(new Blob([beater], { type: "text/javascript" })));
  const main = new BroadcastChannel(channel);
  let shown = document.visibilityState === "visible";
  const show = (on) => {
    shown = on;
    main.postMessage(on ? "on" : "off");
  };
  document.addEventListener("visibilitychange", () => show(document.visibilityState === "visible"));
  document.addEventListener("freeze", () => show(false));
  document.addEventListener("resume", () => show(document.visibilityState === "visible"));
  window.addEventListener("pagehide", () => show(false));
  setInterval(() => {
    if (shown) main.postMessage("alive");
  }, HEARTBEAT_MS);

  // ---- jog: keys and gamepad, only while the deadman is held ----
  const AXES = {
    KeyD: [0, 1], ArrowRight: [0, 1], KeyA: [0, -1], ArrowLeft: [0, -1],
    KeyE: [1, 1], KeyQ: [1, -1],
    KeyW: [2, 1], ArrowUp: [2, 1], KeyS: [2, -1], ArrowDown: [2, -1],
  };
  const held = new Set();
  let sentZero = true;
  const padCommand = () => {
    const pads = navigator.getGamepads ? Array.from(navigator.getGamepads()).filter((p) => p) : [];
    for (const pad of pads) {
      const b = (i) => pad.buttons[i] !== undefined && (pad.buttons[i].pressed || pad.buttons[i].value > 0.5);
      if (!(b(4) || b(5) || b(6) || b(7))) continue;
      const a = (i) => (pad.axes[i] !== undefined && Math.abs(pad.axes[i]) > DEADZONE ? pad.axes[i] : 0);
      return [a(0), -a(3), -a(1)];  // left stick: right / forward; right stick vertical: up
    }
    return null;
  };
  const command = () => {
    const v = [0, 0, 0];
    if (shown && held.has("Space")) {
      for (const code of held) if (AXES[code]) v[AXES[code][0]] += AXES[code][1];
    }
    const pad = shown ? padCommand() : null;
    if (pad) for (let i = 0; i < 3; i++) v[i] += pad[i];
    return v.map((x) => Math.max(-1, Math.min(1, x)));
  };
  const sendJog = () => {
    const v = command();
    const zero = v.every((x) => x === 0);
    if (zero && sentZero) return;
    main.postMessage({ jog: v });
    sentZero = zero;
  };
  const jogKey = (code) => code === "Space" || AXES[code] !== undefined;
  window.addEventListener("keydown", (e) => {
    if (!jogKey(e.code) || (e.target && /^(INPUT|TEXTAREA|SELECT)$/.test(e.target.tagName))) return;
    held.add(e.code);
    if (held.has("Space")) {  // the deadman is held: these keys are the jog's, not viser's
      e.preventDefault();
      e.stopImmediatePropagation();
    }
    sendJog();
  }, true);
  window.addEventListener("keyup", (e) => {
    if (!held.delete(e.code)) return;
    if (e.code === "Space" || held.has("Space")) {
      e.preventDefault();
      e.stopImmediatePropagation();
    }
    sendJog();
  }, true);
  window.addEventListener("blur", () => { held.clear(); sendJog(); });
  document.addEventListener("visibilitychange", sendJog);
  setInterval(sendJog, JOG_SEND_MS);  // a held command is repeated: the server drops stale ones
})();
