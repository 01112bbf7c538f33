// `gridlock serve` as the browser tests start it: a fresh database in `dir`, HTTP and TCP
// on loopback ports of the kernel's choice, no periodic run; fed a scenario's plots over
// TCP and its references over HTTP, then registered once.
import { spawn, spawnSync } from "node:child_process";
import { join } from "node:path";
import { createInterface } from "node:readline";

// Starts the service on `config` with `env` added; resolves to its process and addresses.
// `fail` is called if it exits.
const serve = async (config, dir, env, fail) => {
  const server = spawn("target/release/gridlock", ["serve", "--config", config], {
    stdio: ["ignore", "ignore", "pipe"],
    env: { ...process.env, NO_COLOR: "1", GRIDLOCK_SERVER__HTTP: "127.0.0.1:0", GRIDLOCK_SERVER__TCP: "127.0.0.1:0",
      GRIDLOCK_SERVER__DATABASE: `sqlite://${join(dir, "gridlock.db")}`, GRIDLOCK_REGISTRATION__INTERVAL_S: "100000", ...env },
  });
  server.on("exit", (code) => fail(`serve exited early (${code})`));
  const [http, tcp] = await new Promise((resolve) => {
    createInterface({ input: server.stderr }).on("line", (line) => {
      const h = line.match(/http_addr=(\S+)/), t = line.match(/tcp_addr=(\S+)/);
      if (h && t) resolve([h[1], t[1]]);
    });
  });
  return { server, http, tcp };
};

// Simulates `scenario` into the service and runs the registration once.
const feedAndRun = async ({ http, tcp }, scenario, fail) => {
  const fed = spawnSync("target/release/gridlock", ["simulate", "--scenario", scenario, "--to", `tcp://${tcp}`, "--references-to", `http://${http}`], { stdio: "inherit" });
  if (fed.status !== 0) fail("simulate --to failed");
  const run = await fetch(`http://${http}/api/v1/registration/run`, { method: "POST" });
  if (run.status !== 200) fail(`run answered ${run.status}`);
};

// The service started on `config`, fed `config` as a scenario and registered, with the
// test's `fail` (which stops the service) and a three-minute limit on the whole test.
export const registered = async (config, dir, env) => {
  let server;
  const fail = (msg) => { console.error("FAIL: " + msg); server?.kill("SIGKILL"); process.exit(1); };
  setTimeout(() => fail("timed out"), 180_000).unref();
  const service = await serve(config, dir, env, fail);
  server = service.server;
  await feedAndRun(service, config, fail);
  return { fail, http: service.http, server };
};
