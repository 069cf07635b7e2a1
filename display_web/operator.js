// The operator page: subscribes to /ws/operator and draws what the station publishes.
// The camera arrives as a "frame" JSON text followed by one binary JPEG message.

const canvas = document.getElementById("camera");
const ctx = canvas.getContext("2d");
const $ = (id) => document.getElementById(id);
// The operator token from the URL the station printed: every operator route needs it.
const TOKEN = new URLSearchParams(location.search).get("token");
function withToken(path) {
  const url = new URL(path, location.href);
  if (TOKEN) url.searchParams.set("token", TOKEN);
  return url;
}

let lastDetection = null;
let pendingFrameMeta = null;
let lastImage = null;
const timeline = [];
const MAX_ROWS = 60;

const ms = (s) => (s === null || s === undefined ? "–" : (s * 1000).toFixed(1));
const num = (x, d = 3) => (x === null || x === undefined ? "–" : Number(x).toFixed(d));

function specSize(spec) {
  if (!spec) return "–";
  switch (spec.kind) {
    case "whycon":
      return `⌀ ${num(spec.outer_diameter_mm, 1)} / ${num(spec.inner_diameter_mm, 1)} mm`;
    case "aruco_board":
      return `${spec.cols}×${spec.rows} × ${num(spec.marker_length_mm, 1)} mm, ${spec.dictionary}` +
        (spec.rotation_deg ? `, ${num(spec.rotation_deg, 1)}°` : "");
    case "blank":
      return "";
    default:
      return spec.kind;
  }
}

function setMarkerRow(rowId, m) {
  const cells = $(rowId).querySelectorAll("td");
  cells[0].textContent = m ? String(m.config_id ?? "–") : "–";
  cells[1].textContent = m?.spec?.kind ?? "–";
  cells[2].textContent = specSize(m?.spec);
}

function drawCamera() {
  if (lastImage !== null) {
    if (canvas.width !== lastImage.width || canvas.height !== lastImage.height) {
      canvas.width = lastImage.width;
      canvas.height = lastImage.height;
    }
    ctx.drawImage(lastImage, 0, 0);
  }
  const d = lastDetection;
  if (d && d.found && Array.isArray(d.image_points_px) && d.image_points_px.length > 0) {
    const pts = d.image_points_px;
    ctx.lineWidth = Math.max(2, canvas.width / 320);
    ctx.strokeStyle = d.family === "whycon" ? "#00e5ff" : "#76ff03";
    ctx.fillStyle = ctx.strokeStyle;
    if (d.family === "aruco_board") {
      // Corners come four per marker, OpenCV order: outline each marker.
      for (let k = 0; k + 3 < pts.length; k += 4) {
        ctx.beginPath();
        ctx.moveTo(pts[k][0], pts[k][1]);
        for (let j = 1; j < 4; j++) ctx.lineTo(pts[k + j][0], pts[k + j][1]);
        ctx.closePath();
        ctx.stroke();
      }
    } else {
      ctx.beginPath();
      ctx.moveTo(pts[0][0], pts[0][1]);
      for (const p of pts.slice(1)) ctx.lineTo(p[0], p[1]);
      ctx.closePath();
      ctx.stroke();
    }
    for (const p of pts) ctx.fillRect(p[0] - 2, p[1] - 2, 4, 4);
  }
}

function showDetection(d) {
  lastDetection = d;
  if (!d.found) {
    $("detection-info").textContent = "no marker found";
  } else {
    const t = d.t_cam_marker_m ?? [];
    $("detection-info").textContent =
      `${d.family} config ${d.config_id ?? "?"} · distance ${num(d.distance_m)} m · ` +
      `t_cam_marker ${t.map((v) => num(v)).join(", ")} m · yaw ${d.yaw_rad === null ? "n/a" : num((d.yaw_rad * 180) / Math.PI, 1) + "°"} · ` +
      `quality ${num(d.quality, 2)} · reproj ${num(d.reprojection_error_px, 2)} px`;
  }
  drawCamera();
}

function showState(state) {
  const table = $("state");
  table.replaceChildren();
  for (const [k, v] of Object.entries(state ?? {})) {
    const tr = document.createElement("tr");
    const th = document.createElement("th");
    const td = document.createElement("td");
    th.textContent = k;
    td.textContent = typeof v === "number" ? (Number.isInteger(v) ? String(v) : v.toFixed(3)) :
      typeof v === "object" ? JSON.stringify(v) : String(v);
    tr.append(th, td);
    table.append(tr);
  }
}

function addChange(c) {
  timeline.unshift(c);
  if (timeline.length > MAX_ROWS) timeline.pop();
  const body = $("timeline").querySelector("tbody");
  const tr = document.createElement("tr");
  const cols = [c.config_id, c.kind ?? c.spec?.kind, num(c.t0_s, 3), ms(c.d_fu_s), ms(c.d_ms_s),
    ms(c.d_mu_s), ms(c.d_cp_s), ms(c.d_cl_s), ms(c.d_wait_s), c.invalidated_frames ?? "–"];
  for (const v of cols) {
    const td = document.createElement("td");
    td.textContent = v === undefined || v === null ? "–" : String(v);
    tr.append(td);
  }
  if (c.wrong_model) tr.classList.add("bad");
  body.prepend(tr);
  while (body.children.length > MAX_ROWS) body.lastElementChild.remove();
}

function showRunEnd(m) {
  $("run-end").hidden = false;
  const s = m.summary ?? {};
  $("run-summary").textContent = Object.entries(s).map(([k, v]) =>
    `${k}: ${typeof v === "number" && !Number.isInteger(v) ? v.toFixed(3) : v}`).join(" · ");
  if (m.plot_url) $("plot").src = withToken(m.plot_url).href;
}

function handle(msg) {
  switch (msg.type) {
    case "snapshot":
      for (const key of ["detection", "marker", "pose", "state", "run_end"]) if (msg[key]) handle(msg[key]);
      for (const c of [...(msg.timeline ?? [])]) addChange(c);
      break;
    case "frame":
      pendingFrameMeta = msg;
      $("frame-info").textContent = `t = ${num(msg.t_capture_s, 3)} s · frame ${msg.frame_seq}`;
      break;
    case "detection":
      showDetection(msg);
      break;
    case "marker":
      setMarkerRow("m-commanded", msg.commanded);
      setMarkerRow("m-displayed", msg.displayed);
      break;
    case "pose": {
      const p = msg.position_m ?? [];
      $("pose").textContent = `${msg.frame}: ${p.map((v) => num(v)).join(", ")} m` +
        (msg.yaw_rad === null || msg.yaw_rad === undefined ? "" : ` · yaw ${num((msg.yaw_rad * 180) / Math.PI, 1)}°`) +
        ` · t = ${num(msg.t_s, 2)} s`;
      break;
    }
    case "state":
      showState(msg.state);
      break;
    case "change":
      addChange(msg);
      break;
    case "run_end":
      showRunEnd(msg);
      break;
    default:
      throw new Error(`unknown operator message ${msg.type}`);
  }
}

async function onBinary(data) {
  if (pendingFrameMeta === null) return;
  pendingFrameMeta = null;
  const blob = new Blob([data], { type: "image/jpeg" });
  try {
    lastImage = await createImageBitmap(blob);
  } catch {
    return; // a damaged JPEG: keep the previous frame
  }
  drawCamera();
}

let delayMs = 250;
function connect() {
  const url = withToken("ws/operator");
  url.protocol = location.protocol === "https:" ? "wss:" : "ws:";
  const ws = new WebSocket(url);
  ws.binaryType = "arraybuffer";
  ws.onopen = () => {
    delayMs = 250;
    $("conn").textContent = "connected";
    $("conn").className = "ok";
  };
  ws.onmessage = (ev) => {
    if (typeof ev.data === "string") handle(JSON.parse(ev.data));
    else onBinary(ev.data);
  };
  ws.onclose = (ev) => {
    $("conn").className = "bad";
    if (ev.code === 4401 || ev.code === 4403) {
      // Retrying cannot help: say why (a missing or wrong token, a foreign page).
      $("conn").textContent = `refused: ${ev.reason || ev.code}`;
      return;
    }
    $("conn").textContent = "disconnected: retrying";
    setTimeout(connect, delayMs);
    delayMs = Math.min(5000, delayMs * 2);
  };
}
$("qr-link").href = withToken("qr.svg").href;
connect();
window.dynmarkerOperator = { timeline };
