// calibration.js's pure part: where px/mm comes from (URL, stored calibration, guess).
import assert from "node:assert/strict";
import { test } from "node:test";

import { CARD_WIDTH_MM, STORAGE_KEY, currentPpmm, validPpmm } from "../../display_web/calibration.js";

const storage = (value) => ({ getItem: (k) => (k === STORAGE_KEY ? value : null) });
const broken = { getItem: () => { throw new Error("SecurityError"); } };

test("the URL wins, then the stored calibration, then the 96 dpi guess", () => {
  assert.deepEqual(currentPpmm("?ppmm=10.4", storage("7"), 2), { ppmm: 10.4, source: "url" });
  assert.deepEqual(currentPpmm("?x=1", storage("7.25"), 2), { ppmm: 7.25, source: "calibrated" });
  const guess = currentPpmm("", storage(null), 2);
  assert.equal(guess.source, "guess");
  assert.equal(guess.ppmm, (96 / 25.4) * 2);
  assert.equal(currentPpmm("", broken, 1).source, "guess"); // storage disabled
});

test("values the station would refuse are ignored, not sent", () => {
  for (const bad of ["abc", "10abc", "0.49", "0", "-3", "100.5", "NaN", "Infinity", ""]) {
    assert.equal(validPpmm(bad), null, bad);
    assert.equal(currentPpmm(`?ppmm=${bad}`, storage(bad), 1).source, "guess", bad);
  }
  assert.equal(validPpmm("100"), 100);
  assert.equal(validPpmm(0.51), 0.51);
  assert.equal(validPpmm("0.5"), 0.5); // the bound is inclusive, as in the schema
});

test("the card is ID-1 sized", () => {
  assert.equal(CARD_WIDTH_MM, 85.6);
});
