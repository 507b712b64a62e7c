// Reads an MCAP file with @mcap/core (independent of the Python writer) and prints a JSON summary:
// per-topic message counts, schema names and encodings, and whether the summary/index was present.
import { McapIndexedReader } from "@mcap/core";
import { open } from "node:fs/promises";
import { createRequire } from "node:module";

const require = createRequire(import.meta.url);
const path = process.argv[2];
const fh = await open(path, "r");
const readable = {
  size: async () => BigInt((await fh.stat()).size),
  read: async (offset, length) => {
    const buf = new Uint8Array(Number(length));
    await fh.read(buf, 0, Number(length), Number(offset));
    return buf;
  },
};
let lz4 = null;
try { lz4 = require("lz4js"); } catch { lz4 = null; }
const decompressHandlers = {
  lz4: (data, size) => {
    if (!lz4) throw new Error("lz4js not installed");
    return lz4.decompress(data, Number(size));
  },
};
const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers });
const topics = {};
for (const [id, ch] of reader.channelsById) {
  const schema = reader.schemasById.get(ch.schemaId);
  topics[ch.topic] = { id, schema: schema ? schema.name : "", encoding: ch.messageEncoding, count: 0 };
}
let total = 0;
for await (const msg of reader.readMessages()) {
  const ch = reader.channelsById.get(msg.channelId);
  topics[ch.topic].count += 1;
  total += 1;
}
console.log(JSON.stringify({ total, topics, chunks: reader.chunkIndexes.length }));
await fh.close();
