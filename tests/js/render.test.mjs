// render.js against the Python renderer: every fixture image must match exactly.
// Fixtures come from tests/js/make_render_fixtures.py: set DYNMARKER_RENDER_FIXTURES
// to its output file, or let this test run the generator with $PYTHON (default
// .venv/bin/python).
import assert from "node:assert/strict";
import { execFileSync } from "node:child_process";
import { mkdtempSync, readFileSync } from "node:fs";
import { tmpdir } from "node:os";
import { dirname, join, resolve } from "node:path";
import { test } from "node:test";
import { fileURLToPath } from "node:url";

import {
  beaconDark,
  renderBeaconState,
  SpecDoesNotFitError,
  bitsLookup,
  checkFits,
  greyToRgba,
  renderSpec,
  rotationCosSin,
} from "../../display_web/render.js";

const here = dirname(fileURLToPath(import.meta.url));
const root = resolve(here, "..", "..");

function loadFixtures() {
  let path = process.env.DYNMARKER_RENDER_FIXTURES;
  if (!path) {
    const python = process.env.PYTHON || join(root, ".venv", "bin", "python");
    const out = mkdtempSync(join(tmpdir(), "dynmarker-render-"));
    path = execFileSync(python, [join(here, "make_render_fixtures.py"), out], { cwd: root })
      .toString()
      .trim();
  }
  return JSON.parse(readFileSync(path, "utf8"));
}

const { cases, tables } = loadFixtures();
const bitsFor = bitsLookup(tables);

test("the fixtures cover every kind, rotations and misfits", () => {
  const kinds = new Set(cases.map((c) => c.spec.kind));
  assert.deepEqual([...kinds].sort(), ["aruco_board", "beacon", "blank", "whycon"]);
  assert.ok(cases.some((c) => c.spec.rotation_deg % 90 !== 0 && !c.does_not_fit));
  assert.ok(cases.some((c) => c.does_not_fit));
  assert.ok(cases.filter((c) => !c.does_not_fit).length >= 40);
});

for (const c of cases) {
  test(`render ${c.name}`, () => {
    if (c.does_not_fit) {
      assert.throws(() => checkFits(c.spec, c.screen), SpecDoesNotFitError);
      assert.throws(() => renderSpec(c.spec, c.screen, bitsFor), SpecDoesNotFitError);
      return;
    }
    const got = renderSpec(c.spec, c.screen, bitsFor);
    const want = Buffer.from(c.image_b64, "base64");
    assert.equal(got.length, want.length);
    const W = c.screen.width_px;
    const diffs = [];
    for (let k = 0; k < got.length; k++) {
      if (got[k] !== want[k]) diffs.push([k % W, Math.floor(k / W), got[k], want[k]]);
    }
    assert.deepEqual(diffs.slice(0, 10), [], `${diffs.length} pixels differ (x, y, js, python)`);
    // Not all white or all black: the case draws something (blank excepted).
    const black = got.reduce((n, g) => n + (g === 0), 0);
    // A beacon whose code starts with "0" shows the all-white state first.
    const white = c.spec.kind === "blank" || (c.spec.kind === "beacon" && c.spec.code[0] === "0");
    if (white) assert.equal(black, 0);
    else assert.ok(black > 0 && black < got.length, `black pixels: ${black}`);
  });
}

test("rotationCosSin is exact for multiples of 90 degrees", () => {
  assert.deepEqual(rotationCosSin(0), [1, 0]);
  assert.deepEqual(rotationCosSin(90), [0, 1]);
  assert.deepEqual(rotationCosSin(-90), [0, -1]);
  assert.deepEqual(rotationCosSin(180), [-1, 0]);
  assert.deepEqual(rotationCosSin(-270), [0, 1]);
  assert.deepEqual(rotationCosSin(360), [1, 0]);
  const [c, s] = rotationCosSin(30);
  assert.ok(Math.abs(c - Math.sqrt(3) / 2) < 1e-15 && Math.abs(s - 0.5) < 1e-15);
});

test("greyToRgba writes opaque grey pixels and checks the size", () => {
  const rgba = greyToRgba(Uint8Array.from([0, 255, 7]), new Uint8ClampedArray(12));
  assert.deepEqual([...rgba], [0, 0, 0, 255, 255, 255, 255, 255, 7, 7, 7, 255]);
  assert.throws(() => greyToRgba(new Uint8Array(2), new Uint8ClampedArray(4)), /wrong size/);
});

test("a board without its dictionary's bits is refused clearly", () => {
  const spec = { kind: "aruco_board", dictionary: "DICT_4X4_50", ids: [1], cols: 1, rows: 1,
    marker_length_mm: 10, separation_mm: 0, rotation_deg: 0, center_offset_mm: [0, 0] };
  const screen = { width_px: 100, height_px: 100, px_per_mm: 4 };
  assert.throws(() => renderSpec(spec, screen), /needs the dictionary/);
  assert.throws(() => bitsLookup({})("DICT_4X4_50", 1), /not loaded/);
});

test("a beacon's two states and its chip schedule", () => {
  const c = cases.find((k) => k.name === "beacon_offset");
  const want = Buffer.from(c.image_b64, "base64");
  const dark = renderBeaconState(c.spec, c.screen, true);
  assert.deepEqual(Buffer.from(dark), want);
  assert.ok(renderBeaconState(c.spec, c.screen, false).every((g) => g === 255));
  // Code 1001011, 125 ms chips: dark, light, light, dark, ...; cyclic.
  const states = [0, 130, 260, 380, 500, 630, 760, 880].map((t) => beaconDark(c.spec, t));
  assert.deepEqual(states, [true, false, false, true, false, true, true, true]);
});
