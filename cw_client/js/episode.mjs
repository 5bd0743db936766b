#!/usr/bin/env node
// Play one benchmark pair with zero actions and print the server's episode record:
//   node episode.mjs ADDRESS TASK OFFSET PAIR
import { Client, ProtocolError } from "./client.mjs";

const [address, task, offset, pair] = process.argv.slice(2);
if (!address || !task || offset === undefined || pair === undefined) {
  console.error("usage: node episode.mjs ADDRESS TASK OFFSET PAIR");
  process.exit(2);
}
const keys = process.env.CW_KEY && process.env.CW_SERVER_KEY
  ? { serverKey: process.env.CW_SERVER_KEY, clientKey: process.env.CW_KEY } : {};
const client = new Client(address, { timeoutMs: Number(process.env.CW_TIMEOUT_MS ?? 30000), ...keys });
let session;
try {
  const hello = await client.call("hello", { client: "cw-episode-js", protocol: "1.0" });
  console.log(`hello: protocol ${hello.protocol}, benchmark ${hello.benchmark}`);
  const opened = await client.call("open", { task, offset: Number(offset), pair: Number(pair) });
  session = opened.session;
  const dim = opened.action.shape[0];
  console.log(`open: session ${session}, budget ${opened.budget}, action [${dim}]`);
  const reset = await client.call("reset", {}, session);
  for (const [key, array] of Object.entries(reset.obs)) console.log(`  obs['${key}']: ${array.dtype} [${array.shape}]`);
  let done = false;
  while (!done) {
    const step = await client.call("step", { action: new Array(dim).fill(0) }, session);
    console.log(`step t=${step.t} success=${step.success} done=${step.done} ` +
                `object_position_m=${step.errors.object_position_m.toFixed(4)}`);
    done = step.done;
  }
  const { record } = await client.call("close", {}, session);
  session = undefined;
  console.log("episode record: " + JSON.stringify({ ...record, actions: `${record.actions.length} x ${dim}` }));
} catch (error) {
  if (session) await client.call("close", {}, session).catch(() => {});
  console.error(`cw-episode: error ${error instanceof ProtocolError ? error.message : error}`);
  process.exitCode = 1;
} finally {
  client.close();
}
