// The station <-> display wire protocol, version 1, as a pure module: no DOM,
// no sockets, no clock. It accepts and refuses exactly what Python's
// dynmarker.protocol.messages.parse_message accepts and refuses, with the
// same error codes, so the browser and the headless agent agree on every
// frame (tests/js/protocol.test.mjs runs both on protocol/examples/).
//
// Why a JSON parser of our own: JSON.parse cannot tell 3 from 3.0 (an int
// field refuses 3.0), loses integers above 2**53 and has no depth limit,
// and Python's json differs on all three. Numbers are kept as their source text until a field decides
// what it needs.
//
// Python validates in pydantic's strict JSON mode, so no field coerces: an
// int field takes a JSON integer only (not 3.0, "3" or true), a float field
// any JSON number, a bool field only true/false. pydantic re-reads the text
// as UTF-8, so a lone surrogate escape ("\ud800") anywhere makes the frame
// invalid (bad_message, after the version and type checks).

export const PROTOCOL_VERSION = 1;
export const SUPPORTED_VERSIONS = Object.freeze([1]);
export const MAX_MESSAGE_BYTES = 256 * 1024;
export const MESSAGE_TYPES = Object.freeze([
  "hello", "welcome", "show", "ack", "ping", "pong", "error",
]);
export const ERROR_CODES = Object.freeze([
  "bad_json", "bad_message", "unknown_type", "unsupported_version", "too_large",
  "spec_does_not_fit", "unauthorized", "duplicate_display", "rate_limited",
  "protocol_violation", "internal",
]);

// Mirrors dictionaries.ARUCO_DICTIONARIES (the predefined ones): name -> [bits, ids].
export const ARUCO_DICTIONARIES = Object.freeze({
  DICT_4X4_50: [4, 50], DICT_4X4_100: [4, 100], DICT_4X4_250: [4, 250],
  DICT_4X4_1000: [4, 1000], DICT_5X5_50: [5, 50], DICT_5X5_100: [5, 100],
  DICT_5X5_250: [5, 250], DICT_5X5_1000: [5, 1000], DICT_6X6_50: [6, 50],
  DICT_6X6_100: [6, 100], DICT_6X6_250: [6, 250], DICT_6X6_1000: [6, 1000],
  DICT_7X7_50: [7, 50], DICT_7X7_100: [7, 100], DICT_7X7_250: [7, 250],
  DICT_7X7_1000: [7, 1000], DICT_ARUCO_ORIGINAL: [5, 1024],
  DICT_ARUCO_MIP_36h12: [6, 250], DICT_APRILTAG_16h5: [4, 30], DICT_APRILTAG_25h9: [5, 35],
  DICT_APRILTAG_36h10: [6, 2320], DICT_APRILTAG_36h11: [6, 587],
});
export const MAX_SIZE_MM = 10000.0;
const MAX_SEQ = 2n ** 53n;

/** Every refusal; `code` is one of ERROR_CODES, `seq` the offending show/ack's seq or null. */
export class ProtocolError extends Error {
  constructor(code, message, seq = null) {
    super(message);
    this.name = "ProtocolError";
    this.code = code;
    this.seq = seq;
  }
}

// --- JSON with numbers kept exact ------------------------------------------

/** A JSON number as written: `isInt` for lexemes without fraction or exponent. */
class JNum {
  constructor(text) {
    this.text = text;
    this.isInt = !/[.eE]/.test(text);
  }
}

// Python's json raises RecursionError (-> bad_json) near this nesting depth;
// the exact depth depends on how deep Python's stack already is (994 nested
// arrays parse when parse_message is called from the top level). No valid
// message nests more than 3 deep, so both sides refuse such frames either
// way; only the code can differ within a few levels of the limit.
const MAX_JSON_DEPTH = 994;
// CPython refuses to convert integers with more digits than this (int_max_str_digits).
const MAX_INT_DIGITS = 4300;

class JsonSyntaxError extends Error {}

// With the u flag a surrogate class matches only unpaired halves.
const LONE_SURROGATE = /[\uD800-\uDFFF]/u;

function parseJson(text) {
  let i = 0;
  const n = text.length;
  let loneSurrogate = false;
  const fail = (what) => {
    throw new JsonSyntaxError(`${what} at char ${i}`);
  };
  const ws = () => {
    while (i < n) {
      const c = text.charCodeAt(i);
      if (c === 0x20 || c === 0x09 || c === 0x0a || c === 0x0d) i++;
      else break;
    }
  };
  const value = (depth) => {
    ws();
    if (i >= n) fail("expecting value");
    const c = text[i];
    if (c === "{") return object(depth + 1);
    if (c === "[") return array(depth + 1);
    if (c === '"') return string();
    if (c === "-" || (c >= "0" && c <= "9")) return number();
    if (text.startsWith("true", i)) { i += 4; return true; }
    if (text.startsWith("false", i)) { i += 5; return false; }
    if (text.startsWith("null", i)) { i += 4; return null; }
    // NaN, Infinity and -Infinity included: they are not JSON.
    return fail("expecting value");
  };
  const object = (depth) => {
    if (depth > MAX_JSON_DEPTH) fail("nested too deeply");
    i++;
    const obj = Object.create(null);
    ws();
    if (text[i] === "}") { i++; return obj; }
    for (;;) {
      ws();
      if (text[i] !== '"') fail("expecting property name in double quotes");
      const key = string();
      ws();
      if (text[i] !== ":") fail("expecting ':' delimiter");
      i++;
      obj[key] = value(depth); // a repeated key keeps the last value, as in Python
      ws();
      if (text[i] === ",") { i++; continue; }
      if (text[i] === "}") { i++; return obj; }
      fail("expecting ',' delimiter");
    }
  };
  const array = (depth) => {
    if (depth > MAX_JSON_DEPTH) fail("nested too deeply");
    i++;
    const arr = [];
    ws();
    if (text[i] === "]") { i++; return arr; }
    for (;;) {
      arr.push(value(depth));
      ws();
      if (text[i] === ",") { i++; continue; }
      if (text[i] === "]") { i++; return arr; }
      fail("expecting ',' delimiter");
    }
  };
  const string = () => {
    i++;
    let out = "";
    let start = i;
    for (;;) {
      if (i >= n) fail("unterminated string");
      const c = text.charCodeAt(i);
      if (c === 0x22) {
        out += text.slice(start, i);
        i++;
        if (LONE_SURROGATE.test(out)) loneSurrogate = true;
        return out;
      }
      if (c < 0x20) fail("invalid control character");
      if (c === 0x5c) {
        out += text.slice(start, i);
        const e = text[i + 1];
        const simple = { '"': '"', "\\": "\\", "/": "/", b: "\b", f: "\f", n: "\n", r: "\r", t: "\t" };
        if (e in simple) { out += simple[e]; i += 2; }
        else if (e === "u") {
          const hex = text.slice(i + 2, i + 6);
          if (!/^[0-9a-fA-F]{4}$/.test(hex)) fail("invalid \\uXXXX escape");
          out += String.fromCharCode(parseInt(hex, 16));
          i += 6;
        } else fail("invalid \\escape");
        start = i;
        continue;
      }
      i++;
    }
  };
  const number = () => {
    const m = /^-?(?:0|[1-9][0-9]*)(?:\.[0-9]+)?(?:[eE][-+]?[0-9]+)?/.exec(text.slice(i, i + 5000));
    if (!m) fail("expecting value");
    const num = new JNum(m[0]);
    if (num.isInt && m[0].replace("-", "").length > MAX_INT_DIGITS) fail("integer too long");
    i += m[0].length;
    return num;
  };
  const v = value(0);
  ws();
  if (i !== n) fail("extra data");
  return { value: v, loneSurrogate };
}

// --- pydantic-style field validators ---------------------------------------

class Invalid extends Error {}

const isObj = (v) => v !== null && typeof v === "object" && !Array.isArray(v) && !(v instanceof JNum);
const typeName = (v) =>
  v === null ? "null" : v instanceof JNum ? "number" : Array.isArray(v) ? "array" : typeof v;

/** The integer value of `v` as a BigInt: a JSON integer only (strict: not 3.0, "3" or true). */
function toBigInt(v) {
  if (v instanceof JNum && v.isInt) return BigInt(v.text);
  throw new Invalid(`expected an integer, got ${v instanceof JNum ? v.text : typeName(v)}`);
}

/** The value of a JSON number (integer or not), finite only; nothing else is a float. */
function toFloat(v) {
  if (!(v instanceof JNum)) throw new Invalid(`expected a number, got ${typeName(v)}`);
  const f = Number(v.text);
  if (!Number.isFinite(f)) throw new Invalid("number must be finite");
  return f;
}

const int = ({ ge = null, le = null } = {}) => (v) => {
  const b = toBigInt(v);
  if (ge !== null && b < BigInt(ge)) throw new Invalid(`${b} < ${ge}`);
  if (le !== null && b > BigInt(le)) throw new Invalid(`${b} > ${le}`);
  return Number(b);
};

const float = ({ gt = null, ge = null, le = null } = {}) => (v) => {
  const f = toFloat(v);
  if (gt !== null && !(f > gt)) throw new Invalid(`${f} must be > ${gt}`);
  if (ge !== null && !(f >= ge)) throw new Invalid(`${f} must be >= ${ge}`);
  if (le !== null && !(f <= le)) throw new Invalid(`${f} must be <= ${le}`);
  return f;
};

const bool = () => (v) => {
  if (typeof v === "boolean") return v;
  throw new Invalid(`expected a boolean, got ${typeName(v)}`);
};

const codePoints = (s) => {
  let k = 0;
  for (const _ of s) k++;
  return k;
};

const str = ({ min = null, max = null, pattern = null } = {}) => (v) => {
  if (typeof v !== "string") throw new Invalid(`expected a string, got ${typeName(v)}`);
  const len = codePoints(v); // Python counts code points, JS's .length counts UTF-16 units
  if (min !== null && len < min) throw new Invalid(`string shorter than ${min}`);
  if (max !== null && len > max) throw new Invalid(`string longer than ${max}`);
  if (pattern !== null && !pattern.test(v)) throw new Invalid(`string does not match ${pattern}`);
  return v;
};

const literal = (...values) => (v) => {
  if (typeof v === "string" && values.includes(v)) return v;
  throw new Invalid(`expected one of ${values.join(", ")}`);
};

// version is Literal[1]; parse_message has already refused bools and other numbers.
const versionLiteral = () => (v) => {
  if (v instanceof JNum && Number(v.text) === 1) return 1;
  throw new Invalid("version must be 1");
};

const nullable = (inner) => (v) => (v === null ? null : inner(v));

const tuple = (...items) => (v) => {
  if (!Array.isArray(v)) throw new Invalid(`expected an array, got ${typeName(v)}`);
  if (v.length !== items.length) throw new Invalid(`expected ${items.length} items`);
  return v.map((x, k) => items[k](x));
};

const tupleOf = (item, { min = 0, max = Infinity } = {}) => (v) => {
  if (!Array.isArray(v)) throw new Invalid(`expected an array, got ${typeName(v)}`);
  if (v.length < min || v.length > max) throw new Invalid(`expected ${min}..${max} items`);
  return v.map(item);
};

const REQUIRED = Symbol("required");

/** A pydantic model with extra="forbid": fields are [name, validator, default?]. */
const model = (fields, check = null) => (v) => {
  if (!isObj(v)) throw new Invalid(`expected an object, got ${typeName(v)}`);
  const known = new Set(fields.map((f) => f[0]));
  for (const k of Object.keys(v)) if (!known.has(k)) throw new Invalid(`${k}: extra field`);
  const out = {};
  for (const [name, validate, dflt = REQUIRED] of fields) {
    if (name in v) {
      try {
        out[name] = validate(v[name]);
      } catch (e) {
        if (e instanceof Invalid) throw new Invalid(`${name}: ${e.message}`);
        throw e;
      }
    } else if (dflt === REQUIRED) throw new Invalid(`${name}: field required`);
    else out[name] = typeof dflt === "function" ? dflt() : dflt;
  }
  if (check !== null) check(out);
  return out;
};

const taggedUnion = (tag, variants) => (v) => {
  if (!isObj(v)) throw new Invalid(`expected an object, got ${typeName(v)}`);
  if (!(tag in v)) throw new Invalid(`${tag}: field required`);
  const t = v[tag];
  if (typeof t !== "string" || !(t in variants)) {
    throw new Invalid(`${tag}: expected one of ${Object.keys(variants).join(", ")}`);
  }
  return variants[t](v);
};

// --- the messages (mirrors specs.py, screen.py, messages.py) ---------------

const offsetMm = (v) => {
  const xy = tuple(float(), float())(v);
  if (xy.some((c) => Math.abs(c) > MAX_SIZE_MM)) {
    throw new Invalid(`center_offset_mm exceeds ±${MAX_SIZE_MM} mm`);
  }
  return xy;
};
const OFFSET = ["center_offset_mm", offsetMm, () => [0.0, 0.0]];

const whycon = model(
  [
    OFFSET,
    ["kind", literal("whycon"), "whycon"],
    ["outer_diameter_mm", float({ gt: 0, le: MAX_SIZE_MM })],
    ["inner_diameter_mm", float({ gt: 0, le: MAX_SIZE_MM })],
  ],
  (s) => {
    if (!(s.inner_diameter_mm < s.outer_diameter_mm)) {
      throw new Invalid("inner_diameter_mm must be smaller than outer_diameter_mm");
    }
  },
);

const arucoBoard = model(
  [
    OFFSET,
    ["kind", literal("aruco_board"), "aruco_board"],
    ["dictionary", str(), "DICT_4X4_50"],
    ["ids", tupleOf(int(), { min: 1, max: 1024 })],
    ["cols", int({ ge: 1, le: 64 }), 1],
    ["rows", int({ ge: 1, le: 64 }), 1],
    ["marker_length_mm", float({ gt: 0, le: MAX_SIZE_MM })],
    ["separation_mm", float({ ge: 0, le: MAX_SIZE_MM }), 0.0],
    ["rotation_deg", float({ ge: -360.0, le: 360.0 }), 0.0],
  ],
  (s) => {
    if (!Object.hasOwn(ARUCO_DICTIONARIES, s.dictionary)) {
      throw new Invalid(`unknown ArUco dictionary ${JSON.stringify(s.dictionary)}`);
    }
    if (s.ids.length !== s.cols * s.rows) {
      throw new Invalid(`${s.ids.length} ids for a ${s.cols}x${s.rows} grid`);
    }
    const nIds = ARUCO_DICTIONARIES[s.dictionary][1];
    if (s.ids.some((k) => !(k >= 0 && k < nIds))) {
      throw new Invalid(`ids outside ${s.dictionary} (0..${nIds - 1})`);
    }
    if (new Set(s.ids).size !== s.ids.length) throw new Invalid("ids repeat within one board");
  },
);

const blank = model([OFFSET, ["kind", literal("blank"), "blank"]]);

const markerSpec = taggedUnion("kind", { whycon, aruco_board: arucoBoard, blank });

const screenGeometry = model([
  ["width_px", int({ ge: 16, le: 16384 })],
  ["height_px", int({ ge: 16, le: 16384 })],
  ["px_per_mm", float({ ge: 0.5, le: 100.0 })],
]);

const seqInt = () => int({ ge: 0, le: MAX_SEQ });
const VERSION = ["version", versionLiteral(), 1];

const MESSAGE_MODELS = {
  hello: model([
    VERSION,
    ["type", literal("hello"), "hello"],
    ["display_id", str({ min: 1, max: 64, pattern: /^[A-Za-z0-9_.:-]+$/ })],
    ["agent", literal("headless", "browser")],
    ["screen", screenGeometry],
    ["refresh_hz", float({ ge: 0.0, le: 1000.0 }), 60.0],
    ["token", nullable(str({ max: 256 })), null],
  ]),
  welcome: model([
    VERSION,
    ["type", literal("welcome"), "welcome"],
    ["session_id", str({ min: 1, max: 64 })],
    ["display_id", str({ min: 1, max: 64 })],
    ["read_only", bool(), false],
  ]),
  show: model([
    VERSION,
    ["type", literal("show"), "show"],
    ["seq", seqInt()],
    ["config_id", seqInt()],
    ["spec", markerSpec],
    ["t_sent_station_s", float()],
  ]),
  ack: model([
    VERSION,
    ["type", literal("ack"), "ack"],
    ["seq", seqInt()],
    ["config_id", seqInt()],
    ["stage", literal("received", "displayed")],
    ["t_display_s", float()],
  ]),
  ping: model([
    VERSION,
    ["type", literal("ping"), "ping"],
    ["ping_id", seqInt()],
    ["t1_station_s", float()],
  ]),
  pong: model([
    VERSION,
    ["type", literal("pong"), "pong"],
    ["ping_id", seqInt()],
    ["t1_station_s", float()],
    ["t2_display_s", float()],
    ["t3_display_s", float()],
  ]),
  error: model([
    VERSION,
    ["type", literal("error"), "error"],
    ["code", literal(...ERROR_CODES)],
    ["message", str({ max: 2000 })],
    ["seq", nullable(seqInt()), null],
  ]),
};

const utf8 = new TextEncoder();

/** A received value as JSON text for an error message ("(missing)" when absent). */
function jsonText(v) {
  if (v === undefined) return "(missing)";
  if (v instanceof JNum) return v.text;
  const text = JSON.stringify(v, (k, x) => (x instanceof JNum ? Number(x.text) : x));
  return text.length <= 80 ? text : `${text.slice(0, 77)}...`;
}

/**
 * Parse one text frame into a message (a plain object with every default
 * filled in, numbers as JS numbers), or throw ProtocolError saying why.
 */
export function parseMessage(text) {
  if (typeof text !== "string") throw new TypeError("parseMessage takes a string");
  // Python counts UTF-8 bytes with surrogatepass: 3 per lone surrogate, as TextEncoder's U+FFFD.
  const nBytes = utf8.encode(text).length;
  if (nBytes > MAX_MESSAGE_BYTES) {
    throw new ProtocolError("too_large", `frame of ${nBytes} bytes > ${MAX_MESSAGE_BYTES}`);
  }
  let obj;
  let loneSurrogate;
  try {
    ({ value: obj, loneSurrogate } = parseJson(text));
  } catch (e) {
    if (e instanceof JsonSyntaxError) throw new ProtocolError("bad_json", `not JSON: ${e.message}`);
    throw e;
  }
  if (!isObj(obj)) {
    throw new ProtocolError("bad_message", `expected a JSON object, got ${typeName(obj)}`);
  }
  // Only a seq an error message can carry back: an integer in 0..2**53, not a bool.
  const rawSeq = obj.seq;
  let seq = null;
  if (rawSeq instanceof JNum && rawSeq.isInt) {
    const b = BigInt(rawSeq.text);
    if (b >= 0n && b <= MAX_SEQ) seq = Number(b);
  }
  const version = obj.version;
  const versionOk =
    version instanceof JNum && SUPPORTED_VERSIONS.includes(Number(version.text));
  if (!versionOk) {
    const shown = jsonText(version);
    throw new ProtocolError(
      "unsupported_version",
      `protocol version ${shown} is not supported; supported: ${SUPPORTED_VERSIONS.join(", ")}`,
      seq,
    );
  }
  const type = obj.type;
  if (typeof type !== "string" || !MESSAGE_TYPES.includes(type)) {
    throw new ProtocolError(
      "unknown_type",
      `unknown message type ${jsonText(type)}; known: ${MESSAGE_TYPES.join(", ")}`,
      seq,
    );
  }
  try {
    if (loneSurrogate) throw new Invalid("a string holds a lone surrogate: not valid UTF-8");
    return MESSAGE_MODELS[type](obj);
  } catch (e) {
    if (e instanceof Invalid) throw new ProtocolError("bad_message", `invalid ${type}: ${e.message}`, seq);
    throw e;
  }
}

/** Validate a message object the way the peer will, then encode it as one compact JSON text. */
export function encodeMessage(msg) {
  const text = JSON.stringify(msg);
  parseMessage(text); // never send what the station would refuse
  return text;
}

// --- constructors for what a display sends ---------------------------------

export function hello({ displayId, screen, refreshHz = 60.0, token = null }) {
  const msg = { version: PROTOCOL_VERSION, type: "hello", display_id: displayId, agent: "browser",
    screen: { width_px: screen.width_px, height_px: screen.height_px, px_per_mm: screen.px_per_mm },
    refresh_hz: refreshHz };
  if (token !== null && token !== undefined && token !== "") msg.token = token;
  return msg;
}

export function ack(show, stage, tDisplayS) {
  return { version: PROTOCOL_VERSION, type: "ack", seq: show.seq, config_id: show.config_id,
    stage, t_display_s: tDisplayS };
}

export function pong(ping, t2DisplayS, t3DisplayS) {
  return { version: PROTOCOL_VERSION, type: "pong", ping_id: ping.ping_id,
    t1_station_s: ping.t1_station_s, t2_display_s: t2DisplayS, t3_display_s: t3DisplayS };
}

export function error(code, message, seq = null) {
  return { version: PROTOCOL_VERSION, type: "error", code, message: message.slice(0, 2000), seq };
}
