// Reads an MCAP file with Foxglove's own libraries (@mcap/core, @foxglove/rosmsg,
// @foxglove/rosmsg2-serialization), checking CRCs, and prints per topic as JSON: schema
// name and encoding, message encoding, count, every log time [ns] and the first and last
// messages decoded (typed arrays cut to their first 64 values).
// Usage: node read.mjs FILE.mcap
import { readFileSync } from "node:fs";
import { McapStreamReader } from "@mcap/core";
import { parse } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg2-serialization";

const reader = new McapStreamReader({ validateCrcs: true });
reader.append(readFileSync(process.argv[2]));
const schemas = new Map(), channels = new Map(), topics = {};
let record;
while ((record = reader.nextRecord()) !== undefined) {
  if (record.type === "Schema") {
    const text = new TextDecoder().decode(record.data);
    schemas.set(record.id, { name: record.name, encoding: record.encoding,
                             reader: new MessageReader(parse(text, { ros2: true })) });
  } else if (record.type === "Channel") {
    channels.set(record.id, record);
  } else if (record.type === "Message") {
    const ch = channels.get(record.channelId);
    const schema = schemas.get(ch.schemaId);
    const msg = schema.reader.readMessage(record.data);
    const t = topics[ch.topic] ??= { schema: schema.name, encoding: schema.encoding,
                                     messageEncoding: ch.messageEncoding, count: 0, times: [],
                                     first: null, last: null };
    t.count += 1;
    t.times.push(record.logTime.toString());
    t.first ??= msg;
    t.last = msg;
  }
}
console.log(JSON.stringify(topics, (k, v) => (typeof v === "bigint" ? v.toString()
  : ArrayBuffer.isView(v) ? Array.from(v.slice(0, 64)) : v)));
