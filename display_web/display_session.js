// Display side of one station connection, sans-I/O: the JavaScript twin of
// dynmarker/protocol/display_session.py. No DOM, no socket, no clock: the
// host feeds receiveText(text, now), sends textsToSend(), handles
// eventsReceived() and calls presented(seq, now) once the frame showing a
// seq has been painted. `now` is the display's clock in seconds.
//
// The display's duty towards shows (same rules as the Python session):
// a show with a higher seq than any seen is new: a "show" event is emitted
// and `ack received` queued at once; the current seq again is a
// retransmission: re-acked with the original times, never re-shown; a lower
// seq is stale and ignored; a spec that does not fit is refused with
// spec_does_not_fit and the screen keeps what it had. The hello is resent
// until the station is heard from.

import * as P from "./protocol.js";
import { SpecDoesNotFitError, checkFits } from "./render.js";

const HISTORY = 16; // shows remembered for re-acks
const ERROR_REPLIES_PER_S = 20.0; // never flood a peer that floods us

/** Close codes after which reconnecting cannot help (close_codes.FATAL_CLOSE_CODES). */
export const FATAL_CLOSE_CODES = Object.freeze(new Set([4401, 4403, 4426]));
export const CLOSE_REASONS = Object.freeze({
  4401: "missing or wrong token",
  4403: "this page's origin is not allowed",
  4408: "no hello in time",
  4409: "another display already uses this display id",
  4426: "the station speaks another protocol version",
  4429: "too many messages",
  1001: "station shutting down",
});

/** Reconnect delays in seconds: exponential with jitter, capped (pure; `random` injectable). */
export function* backoffDelaysS({ initialS = 0.2, factor = 1.6, maxS = 5.0, random = Math.random } = {}) {
  let d = initialS;
  for (;;) {
    yield d * (0.75 + 0.5 * random());
    d = Math.min(maxS, d * factor);
  }
}

/** dynmarker/protocol/ratelimit.py's TokenBucket: a clock going backwards adds nothing. */
class TokenBucket {
  constructor(ratePerS, burst) {
    this.rate = ratePerS;
    this.burst = burst;
    this.tokens = burst;
    this.t = null;
  }

  allow(now, cost = 1.0) {
    if (this.t !== null && now > this.t) {
      this.tokens = Math.min(this.burst, this.tokens + (now - this.t) * this.rate);
    }
    if (this.t === null || now > this.t) this.t = now;
    if (this.tokens >= cost) {
      this.tokens -= cost;
      return true;
    }
    return false;
  }
}

export class DisplaySession {
  // (state, message type) -> handler name; anything else is a protocol violation.
  static TRANSITIONS = Object.freeze({
    "awaiting_welcome/welcome": "onWelcome",
    "open/welcome": "onRepeatedWelcome",
    "awaiting_welcome/show": "onShow",
    "open/show": "onShow",
    "awaiting_welcome/ping": "onPing",
    "open/ping": "onPing",
    "awaiting_welcome/error": "onError",
    "open/error": "onError",
  });

  constructor({ displayId, screen, now, refreshHz = 60.0, token = null, helloRetransmitS = 1.0 }) {
    this.screen = screen;
    this.state = "awaiting_welcome";
    this.welcome = null;
    this.currentSeq = -1;
    this.currentConfigId = null;
    this.nStaleShows = 0;
    this.nDuplicateShows = 0;
    this.nViolations = 0;
    this.hello = P.hello({ displayId, screen, refreshHz, token });
    this.helloRetransmitS = helloRetransmitS;
    this.heardFromStation = false;
    this.nextHelloS = now + helloRetransmitS;
    this.shows = new Map(); // seq -> {configId, tReceivedS, tPresentedS}; insertion order
    this.outbox = [];
    this.events = [];
    this.errorBudget = new TokenBucket(ERROR_REPLIES_PER_S, ERROR_REPLIES_PER_S);
    this.send(this.hello);
  }

  // --- the host's API ------------------------------------------------------

  receiveText(text, now) {
    let msg;
    try {
      msg = P.parseMessage(text);
    } catch (e) {
      if (!(e instanceof P.ProtocolError)) throw e;
      this.refuse(e, now);
      return;
    }
    const handler = DisplaySession.TRANSITIONS[`${this.state}/${msg.type}`];
    if (handler === undefined) {
      this.refuse(
        new P.ProtocolError("protocol_violation", `${msg.type} not expected in state ${this.state}`,
          msg.seq ?? null),
        now,
      );
      return;
    }
    this[handler](msg, now);
  }

  /** A binary frame arrived: never parsed, answered with bad_message (PROTOCOL.md). */
  receiveBinary(now) {
    this.refuse(new P.ProtocolError("bad_message", "binary frames are not part of the protocol"), now);
  }

  textsToSend() {
    const out = this.outbox;
    this.outbox = [];
    return out;
  }

  eventsReceived() {
    const out = this.events;
    this.events = [];
    return out;
  }

  /** The frame showing `seq` was painted at `now`: queue `ack displayed` (once per seq). */
  presented(seq, now) {
    const record = this.shows.get(seq);
    if (record === undefined) throw new Error(`seq ${seq} was never requested`);
    if (record.tPresentedS !== null) return;
    record.tPresentedS = now;
    this.send(P.ack({ seq, config_id: record.configId }, "displayed", now));
  }

  getTimer() {
    return this.heardFromStation ? null : this.nextHelloS;
  }

  handleTimer(now) {
    if (!this.heardFromStation && now >= this.nextHelloS) {
      this.send(this.hello);
      this.nextHelloS = now + this.helloRetransmitS;
    }
  }

  // --- internals -----------------------------------------------------------

  send(msg) {
    this.outbox.push(P.encodeMessage(msg));
  }

  refuse(err, now) {
    this.nViolations += 1;
    this.events.push({ type: "violation", code: err.code, message: err.message, seq: err.seq, t_s: now });
    if (this.errorBudget.allow(now)) this.send(P.error(err.code, err.message, err.seq));
  }

  onWelcome(msg, now) {
    this.heardFromStation = true;
    this.state = "open";
    this.welcome = msg;
    this.events.push({ type: "welcomed", sessionId: msg.session_id, readOnly: msg.read_only, t_s: now });
  }

  onRepeatedWelcome() {
    // an answer to a hello we resent: nothing new
  }

  onShow(msg, now) {
    this.heardFromStation = true;
    if (msg.seq < this.currentSeq) {
      this.nStaleShows += 1;
      return;
    }
    if (msg.seq === this.currentSeq) {
      this.nDuplicateShows += 1;
      const r = this.shows.get(msg.seq);
      this.send(P.ack({ seq: msg.seq, config_id: r.configId }, "received", r.tReceivedS));
      if (r.tPresentedS !== null) {
        this.send(P.ack({ seq: msg.seq, config_id: r.configId }, "displayed", r.tPresentedS));
      }
      return;
    }
    try {
      checkFits(msg.spec, this.screen);
    } catch (e) {
      if (!(e instanceof SpecDoesNotFitError)) throw e;
      this.refuse(new P.ProtocolError("spec_does_not_fit", e.message, msg.seq), now);
      return;
    }
    this.currentSeq = msg.seq;
    this.currentConfigId = msg.config_id;
    this.shows.set(msg.seq, { configId: msg.config_id, tReceivedS: now, tPresentedS: null });
    while (this.shows.size > HISTORY) this.shows.delete(this.shows.keys().next().value);
    this.events.push({ type: "show", seq: msg.seq, configId: msg.config_id, spec: msg.spec,
      tSentStationS: msg.t_sent_station_s, t_s: now });
    this.send(P.ack(msg, "received", now));
  }

  onPing(msg, now) {
    this.heardFromStation = true;
    this.events.push({ type: "ping", t1StationS: msg.t1_station_s, t2DisplayS: now });
    this.send(P.pong(msg, now, now));
  }

  onError(msg, now) {
    // Never answer an error with an error: two peers would ping-pong forever.
    this.events.push({ type: "error", code: msg.code, message: msg.message, seq: msg.seq, t_s: now });
  }
}
