// Independent check of a recording with the TypeScript MCAP reader (@mcap/core), not the Python one.
//
//   npm install --prefix /tmp/mcapnode @mcap/core@2 fzstd lz4js
//   NODE_PATH=/tmp/mcapnode/node_modules node bench/check_mcap_node.mjs FILE.mcap [...]
//
// For each file: reads it twice, once through the summary and indexes (McapIndexedReader, as
// Foxglove does) and once record by record with CRC checks (McapStreamReader); both must succeed
// and agree on the message count with the file's statistics. Prints one JSON line per file and
// exits 1 on any error.
import { createRequire } from "node:module";
import { open, readFile } from "node:fs/promises";

const require = createRequire(import.meta.url);
const { McapIndexedReader, McapStreamReader } = require("@mcap/core");
const fzstd = require("fzstd");
const lz4 = require("lz4js");

const decompressHandlers = {
  zstd: (data, size) => fzstd.decompress(data, new Uint8Array(Number(size))),
  lz4: (data, size) => {
    const out = new Uint8Array(Number(size));
    lz4.decompressFrame(data, out);
    return out;
  },
};

async function indexed(path) {
  const handle = await open(path, "r");
  const readable = {
    size: async () => BigInt((await handle.stat()).size),
    read: async (offset, length) => {
      const buf = new Uint8Array(Number(length));
      await handle.read(buf, 0, Number(length), Number(offset));
      return buf;
    },
  };
  try {
    const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers });
    const perTopic = {};
    let count = 0;
    for await (const msg of reader.readMessages()) {
      const topic = reader.channelsById.get(msg.channelId).topic;
      perTopic[topic] = (perTopic[topic] ?? 0) + 1;
      count += 1;
    }
    const stats = reader.statistics ? Number(reader.statistics.messageCount) : null;
    return { count, stats, perTopic, metadata: reader.metadataIndexes.length };
  } finally {
    await handle.close();
  }
}

async function streamed(path) {
  const reader = new McapStreamReader({ decompressHandlers, validateCrcs: true });
  reader.append(await readFile(path));
  let count = 0;
  let footer = false;
  for (let rec; (rec = reader.nextRecord()) !== undefined; ) {
    if (rec.type === "Message") count += 1;
    if (rec.type === "Footer") footer = true;
  }
  if (!reader.done()) throw new Error("stream reader did not reach the end magic");
  return { count, footer };
}

let failed = false;
for (const path of process.argv.slice(2)) {
  try {
    const a = await indexed(path);
    const b = await streamed(path);
    const ok = a.count === b.count && (a.stats === null || a.stats === a.count) && b.footer;
    failed ||= !ok;
    console.log(JSON.stringify({ file: path, ok, indexed: a.count, streamed: b.count,
      statistics: a.stats, metadata: a.metadata, topics: a.perTopic }));
  } catch (err) {
    failed = true;
    console.log(JSON.stringify({ file: path, ok: false, error: String(err) }));
  }
}
process.exit(failed ? 1 : 0);
