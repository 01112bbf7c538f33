// Another system's CAT063 beside gridlock's estimates on the dashboard. The service runs
// the psr scenario (radars with primary channels) with SAC/SIC on its radars and sends
// its CAT063 to its own ASTERIX UDP listener, where it arrives as a second system's
// would. Each radar's row must show the sender operational with the difference from
// gridlock's estimate within one LSB, and the radars with a primary channel the PSR
// difference too; the cells must equal what /api/v1/biases says.
// Usage: node tests/browser/cat063.mjs
import { createSocket } from "node:dgram";
import { mkdtempSync, readFileSync, writeFileSync } from "node:fs";
import { tmpdir } from "node:os";
import { join } from "node:path";
import { launch, waitCount as waitFor } from "./chromium.mjs";
import { registered } from "./service.mjs";

const dir = mkdtempSync(join(tmpdir(), "gridlock-cat063-"));
const config = join(dir, "psr.toml");
let sic = 200;
writeFileSync(config, readFileSync("config/scenarios/psr.toml", "utf8")
  .replaceAll("[[radar]]\n", () => `[[radar]]\nsac = 25\nsic = ${++sic}\n`));
// A free loopback UDP port: the listener, and the CAT063 destination.
const port = await new Promise((resolve) => {
  const s = createSocket("udp4");
  s.bind(0, "127.0.0.1", () => { const p = s.address().port; s.close(() => resolve(p)); });
});

const { fail, http, server } = await registered(config, dir, {
  GRIDLOCK_ASTERIX__UDP: `["127.0.0.1:${port}"]`, GRIDLOCK_ASTERIX__CAT063_DESTINATIONS: `["127.0.0.1:${port}"]`,
  GRIDLOCK_ASTERIX__CAT063_PERIOD_S: "0.5",
});

const browser = await launch(1500);
const page = await browser.newPage();
const errors = [];
page.on("pageerror", (e) => errors.push(e.message));
page.on("console", (m) => { if (m.type() === "error") errors.push("console: " + m.text()); });
await page.goto(`http://${http}/`);
const waitCount = waitFor(page, fail);
await waitCount("#biases tbody tr", 8, "estimate rows (five radars, three primary channels)");
// Each radar's own CAT063 came back operational; the page shows it once the page polls.
let found;
for (let i = 0; i < 60; i++) {
  found = await page.evaluate(async () => {
    const b = await fetch("/api/v1/biases").then((r) => r.json());
    const rows = new Map([...document.querySelectorAll("#biases tbody tr")].map((tr) => [tr.children[0].textContent, tr.lastElementChild.textContent]));
    return b.biases.map((e) => ({ radar: e.radar, reported: e.reported_by, cell: rows.get(e.radar) }));
  });
  const radars = found.filter((f) => !f.radar.endsWith("/psr"));
  if (radars.every((f) => f.reported.length === 1 && f.reported[0].status === "operational" && f.cell.includes("operational"))) break;
  await new Promise((r) => setTimeout(r, 500));
}
for (const f of found) {
  if (f.radar.endsWith("/psr")) {
    if (f.reported.length || f.cell !== "–") fail(`${f.radar}: a channel has no CAT063 of its own (${f.cell})`);
    continue;
  }
  if (f.reported.length !== 1) fail(`${f.radar}: reported_by ${JSON.stringify(f.reported)}`);
  const x = f.reported[0], d = x.difference, p = x.psr_difference;
  if (x.status !== "operational") fail(`${f.radar}: ${x.status}`);
  if (Math.abs(d.range_bias_nm) > 1 / 128 || Math.abs(d.azimuth_bias_deg) > 360 / 65536) fail(`${f.radar}: difference ${JSON.stringify(d)}`);
  if (!f.cell.startsWith("0/1 operational: Δ ")) fail(`${f.radar}: cell "${f.cell}"`);
  const channel = found.some((g) => g.radar === `${f.radar}/psr`);
  if (channel) {
    if (Math.abs(p.range_bias_nm) > 1 / 128 || Math.abs(p.azimuth_bias_deg) > 360 / 65536) fail(`${f.radar}: PSR difference ${JSON.stringify(p)}`);
    if (!f.cell.includes("; PSR Δ ")) fail(`${f.radar}: no PSR difference in "${f.cell}"`);
  } else if (f.cell.includes("PSR")) fail(`${f.radar}: a PSR difference without a channel: "${f.cell}"`);
}
if (errors.length) fail("page errors: " + errors.join("; "));
await browser.close();
server.kill("SIGINT");
const channels = found.filter((f) => f.radar.endsWith("/psr")).length;
console.log(`PASS: ${found.length - channels} radars' CAT063 from a second system shown beside the estimates, ${channels} with the primary's`);
process.exit(0);
