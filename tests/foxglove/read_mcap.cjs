// Read an MCAP file with the libraries Foxglove's app parses files with, and print what they
// decode as JSON on stdout: the header's profile, every channel (topic, schema name and
// encoding, message encoding, message count) and every message decoded.
//
//   NODE_PATH=DIR/node_modules node tests/foxglove/read_mcap.cjs FILE.mcap
//
// @mcap/core's McapIndexedReader (zstd / lz4 chunks through @mcap/support's handlers);
// schemas "ros2msg" parsed by @foxglove/rosmsg (ros2: true) and decoded from CDR by
// @foxglove/rosmsg2-serialization; "ros1msg" by @foxglove/rosmsg and
// @foxglove/rosmsg-serialization; "jsonschema" / "json" by JSON.parse.  Typed arrays become
// arrays and 64-bit integers decimal strings, so Python reads every value back exactly.
"use strict";

const fs = require("fs");
const { McapIndexedReader } = require("@mcap/core");
const { loadDecompressHandlers } = require("@mcap/support");
const { parse } = require("@foxglove/rosmsg");
const ros1 = require("@foxglove/rosmsg-serialization");
const ros2 = require("@foxglove/rosmsg2-serialization");

function readable(path) {
  const fd = fs.openSync(path, "r");
  const size = fs.fstatSync(fd).size;
  return {
    size: async () => BigInt(size),
    read: async (offset, length) => {
      const buf = Buffer.alloc(Number(length));
      fs.readSync(fd, buf, 0, Number(length), Number(offset));
      return new Uint8Array(buf.buffer, buf.byteOffset, buf.byteLength);
    },
  };
}

function decoder(schema, channel) {
  const text = new TextDecoder().decode(schema.data);
  if (schema.encoding === "ros2msg" && channel.messageEncoding === "cdr") {
    const reader = new ros2.MessageReader(parse(text, { ros2: true }));
    return (data) => reader.readMessage(data);
  }
  if (schema.encoding === "ros1msg" && channel.messageEncoding === "ros1") {
    const reader = new ros1.MessageReader(parse(text));
    return (data) => reader.readMessage(data);
  }
  if (channel.messageEncoding === "json") {
    return (data) => JSON.parse(new TextDecoder().decode(data));
  }
  throw new Error(`no Foxglove decoder for ${schema.encoding} / ${channel.messageEncoding}`);
}

function plain(value) {
  if (typeof value === "bigint") return value.toString();
  if (ArrayBuffer.isView(value)) return Array.from(value, plain);
  if (Array.isArray(value)) return value.map(plain);
  if (value && typeof value === "object") {
    const out = {};
    for (const [k, v] of Object.entries(value)) out[k] = plain(v);
    return out;
  }
  return value;
}

async function main() {
  const reader = await McapIndexedReader.Initialize({
    readable: readable(process.argv[2]),
    decompressHandlers: await loadDecompressHandlers(),
  });
  const channels = {};
  const decoders = new Map();
  for (const [id, ch] of reader.channelsById) {
    const schema = reader.schemasById.get(ch.schemaId);
    channels[ch.topic] = {
      schemaName: schema.name, schemaEncoding: schema.encoding, messageEncoding: ch.messageEncoding, count: 0,
    };
    decoders.set(id, decoder(schema, ch));
  }
  const messages = {};
  for await (const m of reader.readMessages()) {
    const topic = reader.channelsById.get(m.channelId).topic;
    channels[topic].count += 1;
    (messages[topic] = messages[topic] || []).push({
      logTime: m.logTime.toString(), message: plain(decoders.get(m.channelId)(m.data)),
    });
  }
  process.stdout.write(JSON.stringify({ profile: reader.header.profile, channels, messages }));
}

main().catch((err) => {
  process.stderr.write(`${err.stack || err}\n`);
  process.exit(1);
});
