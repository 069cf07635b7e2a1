// The marker rasteriser: a pure module (no DOM) that reproduces
// dynmarker/markers/render.py pixel for pixel. Read that module's docstring
// for the rule; every expression below is written in the same order as the
// numpy code so the same IEEE doubles decide every pixel:
//
//   pixel centre (x + 0.5, y + 0.5); cx = W / 2 + off_x * ppmm;
//   dx = px - cx; WhyCon: black when ri*ri <= dx*dx + dy*dy < ro*ro;
//   board: u = c*dx + s*dy + bw*ppmm/2, v = -s*dx + c*dy + bh*ppmm/2,
//   marker by floor(u / pitch), cell by floor(local * cells / L).
//
// The only place the two can differ is Math.cos/Math.sin against the C
// library's for a rotation that is not a multiple of 90 degrees (both are
// within one ulp of the true value, usually identical); multiples of 90
// use exact 1/0/-1 on both sides.

import { ARUCO_DICTIONARIES } from "./protocol.js";

export class SpecDoesNotFitError extends Error {
  constructor(message) {
    super(message);
    this.name = "SpecDoesNotFitError";
  }
}

/** cos and sin of the rotation, exact for multiples of 90 degrees (as render.py). */
export function rotationCosSin(rotationDeg) {
  const q = rotationDeg / 90.0;
  if (q === Math.floor(q)) {
    const k = ((q % 4) + 4) % 4; // Python's % is never negative
    return [[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]][k];
  }
  const a = (rotationDeg * Math.PI) / 180.0;
  return [Math.cos(a), Math.sin(a)];
}

export function cellsOf(spec) {
  return ARUCO_DICTIONARIES[spec.dictionary][0] + 2;
}

/** Width and height of the grid of markers, unrotated, mm (ArucoBoard.board_size_mm). */
export function boardSizeMm(spec) {
  const w = spec.cols * spec.marker_length_mm + (spec.cols - 1) * spec.separation_mm;
  const h = spec.rows * spec.marker_length_mm + (spec.rows - 1) * spec.separation_mm;
  return [w, h];
}

/** Axis-aligned size of the drawing with its quiet zone, mm (the specs' extent_mm). */
export function extentMm(spec) {
  switch (spec.kind) {
    case "blank":
      return [0.0, 0.0];
    case "whycon": {
      const d = spec.outer_diameter_mm + 2 * (0.1 * spec.outer_diameter_mm);
      return [d, d];
    }
    case "beacon":
      return [spec.width_mm, spec.height_mm];
    case "aruco_board": {
      let [w, h] = boardSizeMm(spec);
      const q = spec.marker_length_mm / cellsOf(spec);
      w = w + 2 * q;
      h = h + 2 * q;
      // Python's math.radians multiplies by the constant pi/180.
      const a = spec.rotation_deg * (Math.PI / 180.0);
      const c = Math.abs(Math.cos(a));
      const s = Math.abs(Math.sin(a));
      return [w * c + h * s, w * s + h * c];
    }
    default:
      throw new Error(`unknown marker kind ${spec.kind}`);
  }
}

/** Throw SpecDoesNotFitError, naming the sizes, if the spec does not fit the screen. */
export function checkFits(spec, screen) {
  if (spec.kind === "blank") return;
  const [wMm, hMm] = extentMm(spec);
  const [ox, oy] = spec.center_offset_mm;
  const needW = wMm + 2 * Math.abs(ox);
  const needH = hMm + 2 * Math.abs(oy);
  const sw = screen.width_px / screen.px_per_mm;
  const sh = screen.height_px / screen.px_per_mm;
  const tol = 1e-6;
  if (needW > sw + tol || needH > sh + tol) {
    throw new SpecDoesNotFitError(
      `${spec.kind} needs ${needW.toFixed(1)} x ${needH.toFixed(1)} mm (with quiet zone and ` +
        `offset) but the screen is ${sw.toFixed(1)} x ${sh.toFixed(1)} mm (${screen.width_px} x ` +
        `${screen.height_px} px at ${screen.px_per_mm} px/mm)`,
    );
  }
}

/** Rows and columns that can hold a black pixel (render.py's _window): [x0, x1, y0, y1]. */
function windowOf(spec, screen) {
  const ppmm = screen.px_per_mm;
  const [wMm, hMm] = extentMm(spec);
  const cx = screen.width_px / 2 + spec.center_offset_mm[0] * ppmm;
  const cy = screen.height_px / 2 + spec.center_offset_mm[1] * ppmm;
  const hw = (wMm * ppmm) / 2 + 2;
  const hh = (hMm * ppmm) / 2 + 2;
  const x0 = Math.max(0, Math.floor(cx - hw));
  const x1 = Math.min(screen.width_px, Math.ceil(cx + hw));
  const y0 = Math.max(0, Math.floor(cy - hh));
  const y1 = Math.min(screen.height_px, Math.ceil(cy + hh));
  return [x0, x1, y0, y1];
}

function renderWhycon(spec, screen, out, [x0, x1, y0, y1], cx, cy) {
  const W = screen.width_px;
  const ro = (spec.outer_diameter_mm * screen.px_per_mm) / 2;
  const ri = (spec.inner_diameter_mm * screen.px_per_mm) / 2;
  const ri2 = ri * ri;
  const ro2 = ro * ro;
  for (let y = y0; y < y1; y++) {
    const dy = y + 0.5 - cy;
    const row = y * W;
    for (let x = x0; x < x1; x++) {
      const dx = x + 0.5 - cx;
      const r2 = dx * dx + dy * dy;
      if (r2 >= ri2 && r2 < ro2) out[row + x] = 0;
    }
  }
}

function renderBoard(spec, screen, out, [x0, x1, y0, y1], cx, cy, bitsFor) {
  const W = screen.width_px;
  const ppmm = screen.px_per_mm;
  const [c, s] = rotationCosSin(spec.rotation_deg);
  const [bwMm, bhMm] = boardSizeMm(spec);
  const halfW = (bwMm * ppmm) / 2;
  const halfH = (bhMm * ppmm) / 2;
  const L = spec.marker_length_mm * ppmm;
  const pitch = (spec.marker_length_mm + spec.separation_mm) * ppmm;
  const cells = cellsOf(spec);
  const nCols = spec.cols;
  const nRows = spec.rows;
  const table = spec.ids.map((id) => bitsFor(spec.dictionary, id));
  const ms = -s;
  for (let y = y0; y < y1; y++) {
    const dy = y + 0.5 - cy;
    const sdy = s * dy;
    const cdy = c * dy;
    const rowOff = y * W;
    for (let x = x0; x < x1; x++) {
      const dx = x + 0.5 - cx;
      const u = c * dx + sdy + halfW;
      const v = ms * dx + cdy + halfH;
      const col = Math.floor(u / pitch);
      const row = Math.floor(v / pitch);
      if (!(col >= 0 && col < nCols && row >= 0 && row < nRows)) continue;
      const lu = u - col * pitch;
      const lv = v - row * pitch;
      if (!(lu >= 0 && lu < L && lv >= 0 && lv < L)) continue;
      let cu = Math.floor((lu * cells) / L);
      let cv = Math.floor((lv * cells) / L);
      cu = cu < 0 ? 0 : cu > cells - 1 ? cells - 1 : cu;
      cv = cv < 0 ? 0 : cv > cells - 1 ? cells - 1 : cv;
      if (table[row * nCols + col][cv * cells + cu] === 0) out[rowOff + x] = 0;
    }
  }
}

function renderBeacon(spec, screen, out, [x0, x1, y0, y1], cx, cy, dark) {
  if (!dark) return;
  const W = screen.width_px;
  const hw = (spec.width_mm * screen.px_per_mm) / 2;
  const hh = (spec.height_mm * screen.px_per_mm) / 2;
  for (let y = y0; y < y1; y++) {
    const dy = y + 0.5 - cy;
    if (!(Math.abs(dy) < hh)) continue;
    const row = y * W;
    for (let x = x0; x < x1; x++) {
      const dx = x + 0.5 - cx;
      if (Math.abs(dx) < hw) out[row + x] = 0;
    }
  }
}

/**
 * A beacon's chip at a time since it was first presented, ms: is the patch dark?
 * The rule of dynmarker/markers/beacon.py: chip k from the first refresh at or after
 * k * chip_ms (calling this once per refresh gives exactly that).
 */
export function beaconDark(spec, tSincePresentedMs) {
  const k = Math.floor((tSincePresentedMs + 1e-6) / spec.chip_ms);
  const n = spec.code.length;
  return spec.code[((k % n) + n) % n] === "1";
}

/** A beacon's framebuffer in one state (render.py's render_beacon). */
export function renderBeaconState(spec, screen, dark) {
  checkFits(spec, screen);
  const out = new Uint8Array(screen.width_px * screen.height_px).fill(255);
  const cx = screen.width_px / 2 + spec.center_offset_mm[0] * screen.px_per_mm;
  const cy = screen.height_px / 2 + spec.center_offset_mm[1] * screen.px_per_mm;
  renderBeacon(spec, screen, out, windowOf(spec, screen), cx, cy, dark);
  return out;
}

/**
 * The framebuffer a display shows for `spec`: Uint8Array of height_px * width_px
 * grey levels (0 black, 255 white), row-major. `bitsFor(dictionary, id)` returns
 * a marker's cells including the border, row-major, 1 = white (as aruco_bits).
 * Throws SpecDoesNotFitError when the spec does not fit.
 */
export function renderSpec(spec, screen, bitsFor = null) {
  checkFits(spec, screen);
  const out = new Uint8Array(screen.width_px * screen.height_px).fill(255);
  if (spec.kind === "blank") return out;
  const win = windowOf(spec, screen);
  const cx = screen.width_px / 2 + spec.center_offset_mm[0] * screen.px_per_mm;
  const cy = screen.height_px / 2 + spec.center_offset_mm[1] * screen.px_per_mm;
  switch (spec.kind) {
    case "whycon":
      renderWhycon(spec, screen, out, win, cx, cy);
      break;
    case "beacon":
      renderBeacon(spec, screen, out, win, cx, cy, spec.code[0] === "1");
      break;
    case "aruco_board":
      if (bitsFor === null) throw new Error("an ArUco board needs the dictionary's bits");
      renderBoard(spec, screen, out, win, cx, cy, bitsFor);
      break;
    default:
      throw new Error(`unknown marker kind ${spec.kind}`);
  }
  return out;
}

/** Grey levels into an RGBA buffer (e.g. ImageData.data), opaque. */
export function greyToRgba(grey, rgba) {
  if (rgba.length !== grey.length * 4) throw new Error("RGBA buffer has the wrong size");
  for (let k = 0, j = 0; k < grey.length; k++, j += 4) {
    const g = grey[k];
    rgba[j] = g;
    rgba[j + 1] = g;
    rgba[j + 2] = g;
    rgba[j + 3] = 255;
  }
  return rgba;
}

/**
 * A dictionary table as served at /aruco/<DICT>.json -> bitsFor function.
 * `tables` maps dictionary name to {cells, markers: ["0101...", ...]}.
 */
export function bitsLookup(tables) {
  const cache = new Map();
  return (dictionary, id) => {
    const key = `${dictionary}/${id}`;
    let bits = cache.get(key);
    if (bits === undefined) {
      const table = tables[dictionary];
      if (table === undefined) throw new Error(`dictionary ${dictionary} not loaded`);
      const text = table.markers[id];
      if (text === undefined) throw new Error(`${dictionary} has no id ${id}`);
      bits = Uint8Array.from(text, (ch) => (ch === "1" ? 1 : 0));
      cache.set(key, bits);
    }
    return bits;
  };
}
