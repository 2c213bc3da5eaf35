// Reads every message of an MCAP take with @mcap/core's indexed reader (the reader Foxglove's
// app is built on) and prints {"topics": {topic: count}, "schemas": {topic: schema name},
// "messages": total} as JSON. Usage: node read_take.js TAKE.mcap
// Run by tests/session/test_mcap_indexed_node.py.
"use strict";
const fs = require("node:fs/promises");
const { McapIndexedReader } = require("@mcap/core");
const { FileHandleReadable } = require("@mcap/nodejs");
const zstd = require("@foxglove/wasm-zstd");

async function main(path) {
  await zstd.isLoaded;
  const handle = await fs.open(path, "r");
  try {
    const reader = await McapIndexedReader.Initialize({
      readable: new FileHandleReadable(handle),
      decompressHandlers: {
        zstd: (data, size) => zstd.decompress(data, Number(size)),
      },
    });
    const topics = {};
    const schemas = {};
    for (const channel of reader.channelsById.values()) {
      topics[channel.topic] = 0;
      const schema = reader.schemasById.get(channel.schemaId);
      schemas[channel.topic] = schema ? schema.name : "";
    }
    let messages = 0;
    let lastLogTime = -1n;
    let ordered = true;
    for await (const message of reader.readMessages()) {
      const channel = reader.channelsById.get(message.channelId);
      topics[channel.topic] += 1;
      messages += 1;
      if (message.logTime < lastLogTime) ordered = false;
      lastLogTime = message.logTime;
    }
    const start = reader.statistics ? reader.statistics.messageStartTime.toString() : null;
    process.stdout.write(
      JSON.stringify({ topics, schemas, messages, ordered, message_start_time: start }) + "\n",
    );
  } finally {
    await handle.close();
  }
}

main(process.argv[2]).catch((error) => {
  process.stderr.write(`read_take.js: ${error.stack || error}\n`);
  process.exit(1);
});
