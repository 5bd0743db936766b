// ContactWorld protocol v1 client for Node.js (docs/protocol.md): a REQ socket, msgpack
// frames, Lazy Pirate retries with the same request id, typed errors, checked arrays.
import { randomBytes } from "node:crypto";
import { existsSync, readFileSync } from "node:fs";
import { decode, encode } from "@msgpack/msgpack";
import { Request } from "zeromq";

const DTYPES = {
  "|b1": [Uint8Array, 1], "|u1": [Uint8Array, 1], "|i1": [Int8Array, 1],
  "<u2": [Uint16Array, 2], "<i2": [Int16Array, 2], "<u4": [Uint32Array, 4], "<i4": [Int32Array, 4],
  "<u8": [BigUint64Array, 8], "<i8": [BigInt64Array, 8], "<f4": [Float32Array, 4], "<f8": [Float64Array, 8],
};

/** A reply with `ok: false`: `code` is the protocol's error code (INVALID_ARGUMENT, ...). */
export class ProtocolError extends Error {
  constructor(code, message, retryable = false) {
    super(`${code}: ${message}`);
    this.code = code;
    this.retryable = retryable;
  }
}

/** An {dtype, shape, data} map as {dtype, shape, values: TypedArray}, byte length checked.
 * (`|f2` has no typed array in Node: such arrays keep their raw bytes in `values`.) */
export function decodeArray(value) {
  const { dtype, shape, data } = value;
  if (!(data instanceof Uint8Array)) throw new ProtocolError("INVALID_REPLY", "array data is not bin");
  if (!Array.isArray(shape) || !shape.every((n) => Number.isInteger(n) && n >= 0) || shape.length > 8) {
    throw new ProtocolError("INVALID_REPLY", `bad array shape ${JSON.stringify(shape)}`);
  }
  const count = shape.reduce((a, b) => a * b, 1);
  const [View, size] = DTYPES[dtype] ?? [Uint8Array, dtype === "<f2" ? 2 : NaN];
  if (Number.isNaN(size)) throw new ProtocolError("INVALID_REPLY", `dtype ${dtype} is not allowed`);
  if (data.byteLength !== count * size) {
    throw new ProtocolError("INVALID_REPLY", `array of ${data.byteLength} bytes for shape [${shape}] of ${dtype}`);
  }
  const copy = data.slice(); // aligned, owned bytes (msgpack hands out views into the frame)
  const values = View === Uint8Array ? copy : new View(copy.buffer, 0, count);
  return { dtype, shape, values };
}

function decodeValues(value) {
  if (Array.isArray(value)) return value.map(decodeValues);
  if (value && typeof value === "object" && !(value instanceof Uint8Array)) {
    const keys = Object.keys(value);
    if (keys.length === 3 && "dtype" in value && "shape" in value && "data" in value) return decodeArray(value);
    return Object.fromEntries(keys.map((k) => [k, decodeValues(value[k])]));
  }
  return value;
}

/** The z85 text of `which` ("public-key" or "secret-key") in a ZeroMQ certificate file
 * (`cw-server keys new NAME` writes NAME.key and NAME.key_secret). */
export function readKey(path, which) {
  const found = readFileSync(path, "utf8").match(new RegExp(`${which} = "([^"]{40})"`));
  if (!found) throw new ProtocolError("INVALID_ARGUMENT", `${path} holds no ${which}`);
  return found[1];
}

export class Client {
  /** @param {string} address e.g. "tcp://127.0.0.1:5555"
   *  serverKey: the server's public key (z85 text or its server.key file) and clientKey:
   *  this user's NAME.key_secret file turn on CURVE (docs/protocol.md, "Security"). */
  constructor(address = "tcp://127.0.0.1:5555", { timeoutMs = 30000, retries = 3, serverKey, clientKey } = {}) {
    this.address = address;
    this.timeoutMs = timeoutMs;
    this.retries = retries;
    this.prefix = randomBytes(8).toString("hex");
    this.counter = 0;
    this.socket = null;
    this.curve = {};
    if ((serverKey === undefined) !== (clientKey === undefined)) throw new Error("CURVE needs serverKey and clientKey");
    if (serverKey !== undefined) {
      this.curve = {
        curveServerKey: serverKey.length === 40 && !existsSync(serverKey) ? serverKey : readKey(serverKey, "public-key"),
        curvePublicKey: readKey(clientKey, "public-key"), curveSecretKey: readKey(clientKey, "secret-key"),
      };
    }
  }

  connect() {
    // one routing id for all sockets of this client: without authentication the server keeps
    // session-less replies per routing id, so a retry on a new socket finds its reply
    this.socket = new Request({ linger: 0, receiveTimeout: this.timeoutMs, routingId: `cw-${this.prefix}`, ...this.curve });
    this.socket.connect(this.address);
  }

  close() {
    if (this.socket) this.socket.close();
    this.socket = null;
  }

  /** One request; the reply body, or a thrown ProtocolError. Retries resend the same id. */
  async call(op, body = {}, session = undefined) {
    const id = `${this.prefix}-${++this.counter}`;
    const request = { v: 1, id, op, body };
    if (session !== undefined) request.session = session;
    const frame = encode(request);
    for (let attempt = 0; attempt <= this.retries; attempt++) {
      if (!this.socket) this.connect();
      try {
        await this.socket.send(frame);
        const [reply] = await this.socket.receive();
        const message = decode(reply);
        if (message.id !== id && message.id !== null) continue; // a stale reply of an earlier attempt
        if (!message.ok) throw new ProtocolError(message.error.code, message.error.message, message.error.retryable);
        return decodeValues(message.body);
      } catch (error) {
        if (error instanceof ProtocolError) throw error;
        if (error.code !== "EAGAIN") throw error;
        this.close(); // Lazy Pirate: a REQ socket that timed out cannot send again
      }
    }
    throw new ProtocolError("DEADLINE_EXCEEDED", `no reply to ${op} after ${this.retries + 1} attempts of ${this.timeoutMs} ms`, true);
  }
}
