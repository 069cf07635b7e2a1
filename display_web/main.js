// The browser display: DOM, canvas and socket around the pure modules.
//
// Timing rule (what the station's a(t) timeline relies on): `ack received`
// goes out when a show arrives; the marker is drawn with putImageData inside
// a requestAnimationFrame callback, so it is part of that frame's paint; the
// `ack displayed` goes out from the *next* rAF callback, which the browser
// runs only after the previous frame's rendering update (paint included) has
// finished. It is never sent before the paint. The rAF loop runs all the
// time so the next callback comes one frame later, not whenever the page
// happens to ask. Times are performance.timeOrigin + performance.now(), in
// seconds (the protocol's unit).

import { CLOSE_REASONS, DisplaySession, FATAL_CLOSE_CODES, backoffDelaysS } from "./display_session.js";
import { calibrate, currentPpmm } from "./calibration.js";
import {
  beaconDark,
  bitsLookup,
  checkFits,
  greyToRgba,
  renderBeaconState,
  renderSpec,
} from "./render.js";

const nowS = () => (performance.timeOrigin + performance.now()) / 1000;

const params = new URLSearchParams(location.search);
const canvas = document.getElementById("screen");
const ctx = canvas.getContext("2d", { alpha: false });
const statusEl = document.getElementById("status");
const noticeEl = document.getElementById("notice");

// --- state -----------------------------------------------------------------

const state = {
  connected: false,
  welcomed: false,
  sessionId: null,
  fatal: null,
  lastError: null,
  screen: null, // {width_px, height_px, px_per_mm}
  ppmmSource: "guess",
  lastSeq: null,
  lastConfigId: null,
  lastDisplayedSeq: null,
  clockOffsetS: null, // display − station, from pings: includes the one-way delay
  refreshHz: 60.0,
  nShows: 0,
  nDisplayed: 0,
  wakeLock: "none",
};
window.dynmarkerDisplay = state; // for the curious and for tests; nothing reads it back

let session = null;
let ws = null;
let reconnectTimer = null;
let backoff = backoffDelaysS();
let currentSpec = { kind: "blank", center_offset_mm: [0, 0] };

function displayId() {
  const fromUrl = params.get("id");
  if (fromUrl && /^[A-Za-z0-9_.:-]{1,64}$/.test(fromUrl)) return fromUrl;
  try {
    let id = localStorage.getItem("dynmarker.display_id");
    if (!id) {
      const rnd = new Uint8Array(4);
      crypto.getRandomValues(rnd);
      id = `browser-${[...rnd].map((b) => b.toString(16).padStart(2, "0")).join("")}`;
      localStorage.setItem("dynmarker.display_id", id);
    }
    return id;
  } catch {
    return "browser";
  }
}
const DISPLAY_ID = displayId();

// --- ArUco dictionaries, fetched from the station on first use --------------

const tables = {};
const tableFetches = new Map();
const bitsFor = bitsLookup(tables);

function ensureDictionary(name) {
  if (tables[name]) return Promise.resolve();
  if (!tableFetches.has(name)) {
    const p = fetch(new URL(`aruco/${name}.json`, location.href))
      .then((r) => {
        if (!r.ok) throw new Error(`aruco/${name}.json: HTTP ${r.status}`);
        return r.json();
      })
      .then((t) => {
        tables[name] = t;
      })
      .finally(() => tableFetches.delete(name));
    tableFetches.set(name, p);
  }
  return tableFetches.get(name);
}

// --- canvas: one marker pixel on one device pixel ----------------------------

let devicePx = null; // [w, h] from ResizeObserver's devicePixelContentBoxSize when available

function measureScreen() {
  const dpr = window.devicePixelRatio || 1;
  const [w, h] = devicePx ?? [Math.round(innerWidth * dpr), Math.round(innerHeight * dpr)];
  const { ppmm, source } = currentPpmm(location.search, localStorage, dpr);
  state.ppmmSource = source;
  return { width_px: Math.max(16, w), height_px: Math.max(16, h), px_per_mm: ppmm };
}

function applyScreen(screen) {
  const dpr = window.devicePixelRatio || 1;
  canvas.width = screen.width_px;
  canvas.height = screen.height_px;
  if (devicePx === null) {
    // Without devicePixelContentBoxSize, size the element so its CSS box is
    // exactly the backing store divided by the ratio.
    canvas.style.width = `${screen.width_px / dpr}px`;
    canvas.style.height = `${screen.height_px / dpr}px`;
  }
  ctx.imageSmoothingEnabled = false;
  state.screen = screen;
}

function rasterise(spec, screen) {
  const grey = renderSpec(spec, screen, bitsFor);
  const image = new ImageData(screen.width_px, screen.height_px);
  greyToRgba(grey, image.data);
  return image;
}

// A beacon blinks: both states rasterised once, the state picked on every refresh from
// the time since its first frame (markers/beacon.py's rule; the ack carries that frame).
let beacon = null; // {spec, dark: ImageData, light: ImageData, t0Ms, shownDark}

function beaconImages(spec, screen) {
  const out = {};
  for (const [key, dark] of [["dark", true], ["light", false]]) {
    const img = new ImageData(screen.width_px, screen.height_px);
    greyToRgba(renderBeaconState(spec, screen, dark), img.data);
    out[key] = img;
  }
  return out;
}

function beaconFrame(ts) {
  if (beacon === null) return;
  if (beacon.t0Ms === null) {
    beacon.t0Ms = ts;
    beacon.shownDark = beacon.spec.code[0] === "1";
    return;
  }
  const dark = beaconDark(beacon.spec, ts - beacon.t0Ms);
  if (dark !== beacon.shownDark) {
    ctx.putImageData(dark ? beacon.dark : beacon.light, 0, 0);
    beacon.shownDark = dark;
  }
}

// --- the frame loop ----------------------------------------------------------

let frameNo = 0;
let pendingFrame = null; // {session, seq, spec, image}: to draw in the next rAF callback
let drawnFrame = null; // {session, seq, frameNo}: drawn, waiting for its paint to finish
let lastFrameTs = null;
const intervals = [];

function frame(ts) {
  frameNo += 1;
  if (drawnFrame !== null && frameNo > drawnFrame.frameNo) {
    // This callback runs after the rendering update of the frame that drew it.
    const done = drawnFrame;
    drawnFrame = null;
    if (done.session === session) {
      done.session.presented(done.seq, nowS());
      state.lastDisplayedSeq = done.seq;
      state.nDisplayed += 1;
      flush();
    }
  }
  if (pendingFrame !== null) {
    const p = pendingFrame;
    pendingFrame = null;
    ctx.putImageData(p.image, 0, 0);
    currentSpec = p.spec;
    beacon =
      p.spec.kind === "beacon"
        ? { spec: p.spec, ...beaconImages(p.spec, state.screen), t0Ms: null, shownDark: null }
        : null;
    if (p.seq !== null) drawnFrame = { session: p.session, seq: p.seq, frameNo };
  }
  beaconFrame(ts);
  if (lastFrameTs !== null) {
    intervals.push(ts - lastFrameTs);
    if (intervals.length > 120) intervals.shift();
  }
  lastFrameTs = ts;
  requestAnimationFrame(frame);
}

function refreshHzEstimate() {
  if (intervals.length < 10) return 60.0;
  const sorted = [...intervals].sort((a, b) => a - b);
  const median = sorted[Math.floor(sorted.length / 2)];
  return median > 0 ? Math.min(1000, Math.max(1, 1000 / median)) : 60.0;
}

// --- the connection ------------------------------------------------------------

function flush() {
  if (session === null) return;
  const texts = session.textsToSend();
  if (ws !== null && ws.readyState === WebSocket.OPEN) for (const t of texts) ws.send(t);
}

function handleEvents(forSession) {
  for (const ev of forSession.eventsReceived()) {
    switch (ev.type) {
      case "welcomed":
        state.welcomed = true;
        state.sessionId = ev.sessionId;
        backoff = backoffDelaysS();
        break;
      case "show":
        state.lastSeq = ev.seq;
        state.lastConfigId = ev.configId;
        state.nShows += 1;
        prepareShow(forSession, ev);
        break;
      case "ping": {
        const sample = ev.t2DisplayS - ev.t1StationS;
        state.clockOffsetS = state.clockOffsetS === null ? sample : Math.min(state.clockOffsetS, sample);
        break;
      }
      case "error":
      case "violation":
        state.lastError = `${ev.code}: ${ev.message}`;
        break;
      default:
        throw new Error(`unknown display session event ${ev.type}`);
    }
  }
}

let latestRequest = null;

async function prepareShow(forSession, ev) {
  latestRequest = ev;
  try {
    if (ev.spec.kind === "aruco_board") await ensureDictionary(ev.spec.dictionary);
    if (latestRequest !== ev || forSession !== session) return; // superseded while fetching
    const image = rasterise(ev.spec, forSession.screen);
    pendingFrame = { session: forSession, seq: ev.seq, spec: ev.spec, image };
  } catch (e) {
    state.lastError = `cannot draw seq ${ev.seq}: ${e.message}`;
    forSession.refuse({ code: "internal", message: state.lastError, seq: ev.seq }, nowS());
    flush();
  }
}

function connect() {
  reconnectTimer = null;
  const screen = state.screen;
  const url = new URL("ws/display", location.href);
  url.protocol = location.protocol === "https:" ? "wss:" : "ws:";
  url.search = "";
  state.refreshHz = refreshHzEstimate();
  const s = new DisplaySession({ displayId: DISPLAY_ID, screen, now: nowS(),
    refreshHz: state.refreshHz, token: params.get("token") });
  const sock = new WebSocket(url);
  session = s;
  ws = sock;
  state.welcomed = false;
  state.clockOffsetS = null; // a restarted station may run on another clock
  sock.onopen = () => {
    if (ws !== sock) return;
    state.connected = true;
    flush();
  };
  sock.onmessage = (ev) => {
    if (ws !== sock) return;
    const now = nowS();
    if (typeof ev.data !== "string") {
      s.receiveBinary(now);
    } else {
      s.receiveText(ev.data, now);
    }
    handleEvents(s);
    flush();
  };
  sock.onclose = (ev) => {
    if (ws !== sock) return;
    state.connected = false;
    state.welcomed = false;
    ws = null;
    const why = `${ev.code} ${CLOSE_REASONS[ev.code] ?? ""} ${ev.reason}`.trim();
    if (FATAL_CLOSE_CODES.has(ev.code)) {
      state.fatal = `station closed the connection: ${why}; not reconnecting`;
      return;
    }
    if (ev.code !== 1000 && ev.code !== 1006) state.lastError = `station closed the connection: ${why}`;
    scheduleReconnect(backoff.next().value);
  };
}

function scheduleReconnect(delayS) {
  if (reconnectTimer !== null) return;
  reconnectTimer = setTimeout(connect, delayS * 1000);
}

/** Screen geometry changed (resize, rotation, calibration): redraw and say hello again. */
function reconfigure() {
  const screen = measureScreen();
  const old = state.screen;
  if (old && old.width_px === screen.width_px && old.height_px === screen.height_px &&
      old.px_per_mm === screen.px_per_mm) {
    return;
  }
  applyScreen(screen);
  let spec = currentSpec;
  try {
    checkFits(spec, screen);
  } catch {
    spec = { kind: "blank", center_offset_mm: [0, 0] };
  }
  try {
    pendingFrame = { session, seq: null, spec, image: rasterise(spec, screen) };
  } catch {
    pendingFrame = null; // a dictionary not loaded yet: the station will show it again
  }
  if (ws !== null) {
    const old = ws;
    ws = null;
    old.close(1000, "screen geometry changed");
  }
  if (reconnectTimer !== null) {
    clearTimeout(reconnectTimer);
    reconnectTimer = null;
  }
  connect();
}

setInterval(() => {
  if (session === null) return;
  const t = session.getTimer();
  if (t !== null && nowS() >= t) {
    session.handleTimer(nowS());
    flush();
  }
}, 100);

// --- fullscreen, wake lock, status -------------------------------------------

const video = document.getElementById("keepawake");
let wakeLock = null;

async function keepAwake() {
  if (document.visibilityState !== "visible") return;
  if ("wakeLock" in navigator && window.isSecureContext) {
    try {
      wakeLock = await navigator.wakeLock.request("screen");
      state.wakeLock = "screen wake lock held";
      wakeLock.addEventListener("release", () => {
        state.wakeLock = "wake lock released";
      });
      return;
    } catch (e) {
      state.wakeLock = `wake lock refused (${e.name}); using a looping video`;
    }
  } else {
    state.wakeLock = "no wake lock here; using a looping video";
  }
  // Fallback: a muted looping video keeps many mobile browsers from sleeping.
  video.play().catch(() => {
    state.wakeLock += " (tap to start it)";
  });
}

document.addEventListener("visibilitychange", () => {
  // The browser drops the wake lock whenever the page is hidden.
  if (document.visibilityState === "visible") keepAwake();
});

function fullscreenSupported() {
  return Boolean(document.documentElement.requestFullscreen || document.documentElement.webkitRequestFullscreen);
}

function isFullscreen() {
  return Boolean(document.fullscreenElement || document.webkitFullscreenElement) ||
    matchMedia("(display-mode: fullscreen), (display-mode: standalone)").matches;
}

canvas.addEventListener("click", () => {
  keepAwake();
  if (isFullscreen()) return;
  const el = document.documentElement;
  const request = el.requestFullscreen?.bind(el) ?? el.webkitRequestFullscreen?.bind(el);
  if (request) {
    Promise.resolve(request({ navigationUI: "hide" })).catch((e) => {
      state.lastError = `fullscreen refused: ${e.message}`;
    });
  }
});

document.getElementById("btn-calibrate").addEventListener("click", (ev) => {
  ev.stopPropagation();
  startCalibration();
});

async function startCalibration() {
  const dpr = window.devicePixelRatio || 1;
  const ppmm = await calibrate(document, localStorage, { initialPpmm: state.screen.px_per_mm, devicePixelRatio: dpr });
  if (ppmm !== null) {
    if (params.has("ppmm")) {
      // The URL's value would win over the calibration: drop it.
      params.delete("ppmm");
      history.replaceState(null, "", `${location.pathname}?${params}`);
    }
    reconfigure();
  }
}

const fmtS = (s) => (s === null ? "–" : `${(s * 1000).toFixed(1)} ms`);

function renderStatus() {
  document.body.classList.toggle("fullscreen", isFullscreen());
  const sc = state.screen;
  const lines = [
    `${state.connected ? (state.welcomed ? "connected" : "connecting…") : "disconnected"}` +
      ` · ${DISPLAY_ID}${state.sessionId ? ` · session ${state.sessionId}` : ""}`,
    sc ? `${sc.width_px}×${sc.height_px} px · ${sc.px_per_mm.toFixed(3)} px/mm (${state.ppmmSource})` +
      ` · ${(sc.width_px / sc.px_per_mm).toFixed(0)}×${(sc.height_px / sc.px_per_mm).toFixed(0)} mm` : "",
    `last seq ${state.lastSeq ?? "–"} (config ${state.lastConfigId ?? "–"}) · displayed ${state.lastDisplayedSeq ?? "–"}`,
    `clock offset ≤ ${fmtS(state.clockOffsetS)} (display − station, incl. one-way delay) · ${state.refreshHz.toFixed(0)} Hz`,
    state.wakeLock,
  ];
  if (state.ppmmSource === "guess") lines.push("pixel size is a guess: calibrate or open with ?ppmm=");
  if (state.fatal) lines.push(state.fatal);
  if (state.lastError) lines.push(`last error: ${state.lastError}`);
  if (!fullscreenSupported()) lines.push("no Fullscreen API here: use Share → Add to Home Screen");
  statusEl.querySelector("pre").textContent = lines.filter(Boolean).join("\n");
}
setInterval(renderStatus, 250);

if (!window.isSecureContext) {
  noticeEl.textContent =
    "Not a secure context (plain http): the Screen Wake Lock API is unavailable, so the " +
    "screen may sleep. Start the station with --tls auto and open the https:// URL; " +
    "meanwhile a silent looping video tries to keep it awake.";
  noticeEl.hidden = false;
}

// --- start -------------------------------------------------------------------

if ("ResizeObserver" in window) {
  let resizeTimer = null;
  const ro = new ResizeObserver((entries) => {
    const e = entries[entries.length - 1];
    const box = e.devicePixelContentBoxSize?.[0];
    const dpr = window.devicePixelRatio || 1;
    const css = [Math.round(e.contentRect.width * dpr), Math.round(e.contentRect.height * dpr)];
    // The exact device-pixel box where the browser has it; an emulated ratio (DevTools,
    // Playwright) can leave it at ratio 1, so it must agree with CSS size * ratio to a pixel.
    const agrees = box && Math.abs(box.inlineSize - css[0]) <= 1 && Math.abs(box.blockSize - css[1]) <= 1;
    devicePx = agrees ? [box.inlineSize, box.blockSize] : css;
    clearTimeout(resizeTimer);
    // Debounced: a rotation or fullscreen change fires a burst of resizes.
    resizeTimer = setTimeout(reconfigure, state.screen === null ? 0 : 200);
  });
  try {
    ro.observe(canvas, { box: "device-pixel-content-box" });
  } catch {
    ro.observe(canvas);
  }
} else {
  addEventListener("resize", reconfigure);
  reconfigure();
}
requestAnimationFrame(frame);
keepAwake();
// The controller's default dictionaries (id banks, detector), fetched now so the first
// ArUco show is drawn without a round trip; any other is fetched on first use.
for (const name of ["DICT_4X4_50", "DICT_4X4_100"]) ensureDictionary(name).catch(() => {});
if (params.get("calibrate") === "1") {
  const waitForScreen = setInterval(() => {
    if (state.screen !== null) {
      clearInterval(waitForScreen);
      startCalibration();
    }
  }, 20);
}
