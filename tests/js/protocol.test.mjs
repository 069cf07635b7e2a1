// protocol.js against Python's parse_message: the same verdict (message, or
// error code and seq) on protocol/examples/ and on a corpus of mutations.
// Fixtures come from tests/js/make_protocol_fixtures.py: set
// DYNMARKER_PROTOCOL_FIXTURES to its output file, or let this test run it with
// $PYTHON (default .venv/bin/python).
import assert from "node:assert/strict";
import { execFileSync } from "node:child_process";
import { existsSync, mkdtempSync, readdirSync, readFileSync } from "node:fs";
import { tmpdir } from "node:os";
import { dirname, join, resolve } from "node:path";
import { test } from "node:test";
import { fileURLToPath } from "node:url";

import * as P from "../../display_web/protocol.js";

const here = dirname(fileURLToPath(import.meta.url));
const root = resolve(here, "..", "..");

function loadFixtures() {
  let path = process.env.DYNMARKER_PROTOCOL_FIXTURES;
  if (!path) {
    const python = process.env.PYTHON || join(root, ".venv", "bin", "python");
    const out = mkdtempSync(join(tmpdir(), "dynmarker-protocol-"));
    path = execFileSync(python, [join(here, "make_protocol_fixtures.py"), out], { cwd: root })
      .toString()
      .trim();
  }
  return JSON.parse(readFileSync(path, "utf8"));
}

function verdict(text) {
  try {
    return { message: P.parseMessage(text) };
  } catch (e) {
    if (!(e instanceof P.ProtocolError)) throw e;
    return { code: e.code, seq: e.seq };
  }
}

const { cases } = loadFixtures();

test("the corpus is large and has every verdict", () => {
  assert.ok(cases.length > 1000, `${cases.length} cases`);
  const codes = new Set(cases.map((c) => c.code ?? "ok"));
  for (const code of ["ok", "bad_json", "bad_message", "unknown_type", "unsupported_version", "too_large"]) {
    assert.ok(codes.has(code), `no case with verdict ${code}`);
  }
});

test("protocol.js gives Python's verdict on every frame", () => {
  const mismatches = [];
  for (const c of cases) {
    const got = verdict(c.text);
    const want = c.code !== undefined ? { code: c.code, seq: c.seq } : { message: c.message };
    try {
      assert.deepEqual(JSON.parse(JSON.stringify(got)), want);
    } catch {
      mismatches.push({ text: c.text.slice(0, 300), got, want });
    }
  }
  assert.deepEqual(mismatches.slice(0, 5), [], `${mismatches.length} of ${cases.length} differ`);
});

// protocol/examples/{valid,invalid}: whatever their layout, valid ones parse and
// invalid ones do not (the exact verdicts are already compared above).
function exampleFiles(kind) {
  const dir = join(root, "protocol", "examples", kind);
  if (!existsSync(dir)) return [];
  const walk = (d) =>
    readdirSync(d, { withFileTypes: true }).flatMap((e) =>
      e.isDirectory() ? walk(join(d, e.name)) : [join(d, e.name)],
    );
  return walk(dir).filter((f) => f.endsWith(".json"));
}

test("every valid example parses and every invalid one is refused", () => {
  for (const f of exampleFiles("valid")) {
    assert.doesNotThrow(() => P.parseMessage(readFileSync(f, "utf8")), f);
  }
  const expectedPath = join(root, "protocol", "examples", "invalid", "EXPECTED.json");
  const expected = existsSync(expectedPath) ? JSON.parse(readFileSync(expectedPath, "utf8")) : {};
  for (const f of exampleFiles("invalid")) {
    if (f === expectedPath) continue;
    const name = f.slice(f.lastIndexOf("/") + 1);
    assert.throws(
      () => P.parseMessage(readFileSync(f, "utf8")),
      (e) => e instanceof P.ProtocolError && (expected[name] === undefined || e.code === expected[name]),
      `${name}: expected ${expected[name] ?? "a ProtocolError"}`,
    );
  }
  assert.ok(exampleFiles("valid").length > 0, "no valid examples found");
});

test("the display's own messages are valid and round-trip", () => {
  const h = P.hello({ displayId: "tab-1", screen: { width_px: 800, height_px: 600, px_per_mm: 4.2 }, token: "" });
  assert.deepEqual(P.parseMessage(P.encodeMessage(h)), { ...h, token: null });
  const show = { seq: 3, config_id: 7 };
  const a = P.parseMessage(P.encodeMessage(P.ack(show, "displayed", 1234.5)));
  assert.equal(a.stage, "displayed");
  assert.equal(a.t_display_s, 1234.5);
  const ping = { ping_id: 4, t1_station_s: 0.1 + 0.2 };
  const p = P.parseMessage(P.encodeMessage(P.pong(ping, 5, 6)));
  assert.equal(p.t1_station_s, 0.1 + 0.2); // echoed bit for bit: the station compares t1 exactly
  assert.throws(() => P.encodeMessage(P.ack(show, "shown", 1)), /bad_message|invalid ack/);
});

test("messages larger than the limit are too_large before parsing", () => {
  const big = JSON.stringify({ version: 1, type: "error", code: "internal", message: "é".repeat(140000) });
  assert.throws(() => P.parseMessage(big), (e) => e.code === "too_large");
});

test("error messages quote received values as JSON, never as another language would", () => {
  for (const [text, shown] of [
    ['{"version":true,"type":"ping"}', "version true is not supported"],
    ['{"type":"ping"}', "version (missing) is not supported"],
    ['{"version":1,"type":"Ping"}', 'type "Ping"'],
  ]) {
    assert.throws(() => P.parseMessage(text), (e) => e.message.includes(shown), text);
  }
});
