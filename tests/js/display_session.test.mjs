// display_session.js against Python's DisplaySession: the same scripted inputs
// give the same messages (error texts aside) and the same shows to draw.
// Fixtures: tests/js/make_session_fixtures.py (DYNMARKER_SESSION_FIXTURES, or
// run here with $PYTHON, default .venv/bin/python).
import assert from "node:assert/strict";
import { execFileSync } from "node:child_process";
import { mkdtempSync, readFileSync } from "node:fs";
import { tmpdir } from "node:os";
import { dirname, join, resolve } from "node:path";
import { test } from "node:test";
import { fileURLToPath } from "node:url";

import { DisplaySession, backoffDelaysS } from "../../display_web/display_session.js";

const here = dirname(fileURLToPath(import.meta.url));
const root = resolve(here, "..", "..");

function loadFixtures() {
  let path = process.env.DYNMARKER_SESSION_FIXTURES;
  if (!path) {
    const python = process.env.PYTHON || join(root, ".venv", "bin", "python");
    const out = mkdtempSync(join(tmpdir(), "dynmarker-session-"));
    path = execFileSync(python, [join(here, "make_session_fixtures.py"), out], { cwd: root })
      .toString()
      .trim();
  }
  return JSON.parse(readFileSync(path, "utf8"));
}

// Error texts are prose and differ between the languages; code and seq must not.
const normalise = (msg) =>
  msg.type === "error" ? { type: "error", version: msg.version, code: msg.code, seq: msg.seq } : msg;

const { screen, cases } = loadFixtures();

for (const [name, { steps, expected }] of Object.entries(cases)) {
  test(`session: ${name}`, () => {
    const s = new DisplaySession({ displayId: "tab", screen, now: 0.0, refreshHz: 60.0, token: "tk" });
    const drain = () => ({
      sent: s.textsToSend().map((t) => normalise(JSON.parse(t))),
      shows: s.eventsReceived().filter((e) => e.type === "show").map((e) => ({ seq: e.seq, config_id: e.configId })),
    });
    const got = [drain()];
    for (const [kind, a, b] of steps) {
      if (kind === "recv") s.receiveText(a, b);
      else if (kind === "presented") s.presented(a, b);
      else if (kind === "timer") {
        const t = s.getTimer();
        if (t !== null && a >= t) s.handleTimer(a);
      } else throw new Error(`unknown step ${kind}`);
      got.push(drain());
    }
    const want = expected.map((e) => ({ sent: e.sent.map(normalise), shows: e.shows }));
    assert.deepEqual(got, want);
  });
}

test("presenting a seq never requested is an error", () => {
  const s = new DisplaySession({ displayId: "tab", screen, now: 0 });
  assert.throws(() => s.presented(3, 1.0), /never requested/);
});

test("reconnect delays grow, are jittered and capped", () => {
  const mid = backoffDelaysS({ random: () => 0.5 });
  const seq = Array.from({ length: 12 }, () => mid.next().value);
  assert.equal(seq[0], 0.2);
  for (let k = 1; k < seq.length; k++) assert.ok(seq[k] >= seq[k - 1]);
  assert.equal(seq.at(-1), 5.0);
  const low = backoffDelaysS({ random: () => 0 }).next().value;
  const high = backoffDelaysS({ random: () => 0.999999 }).next().value;
  assert.ok(low >= 0.15 && high < 0.25 && low < high);
});

test("a binary frame is refused with bad_message and never parsed (PROTOCOL.md 1)", () => {
  const s = new DisplaySession({ displayId: "tab", screen, now: 0.0 });
  s.textsToSend();
  s.receiveBinary(0.5);
  const sent = s.textsToSend().map((t) => JSON.parse(t));
  assert.deepEqual(sent.map((m) => [m.type, m.code, m.seq]), [["error", "bad_message", null]]);
  assert.equal(s.state, "awaiting_welcome");
});
