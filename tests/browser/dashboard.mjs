// The dashboard in a real browser: starts `gridlock demo`, loads the page in Debian's
// headless Chromium, checks that radars, registration graph, tracks and estimates render
// and that the run button works, and saves a screenshot.
// Usage: node tests/browser/dashboard.mjs [screenshot.png]
import { spawn } from "node:child_process";
import { tmpdir } from "node:os";
import { join } from "node:path";
import { launch, waitCount as waitFor } from "./chromium.mjs";

const shot = process.argv[2] || join(tmpdir(), "gridlock-dashboard.png");
const demo = spawn("target/release/gridlock", ["demo", "--speed", "60", "--linger"], { stdio: ["ignore", "pipe", "inherit"] });
const fail = (msg) => { console.error("FAIL: " + msg); demo.kill("SIGINT"); process.exit(1); };
setTimeout(() => fail("timed out"), 180_000).unref();

const url = await new Promise((resolve) => {
  let out = "";
  demo.stdout.on("data", (d) => {
    out += d;
    const m = out.match(/dashboard: (http:\/\/\S+)/);
    if (m) resolve(m[1]);
  });
  demo.on("exit", (code) => fail(`demo exited early (${code}): ${out}`));
});
console.log("dashboard at", url);

const browser = await launch(1500);
const page = await browser.newPage();
const errors = [];
page.on("pageerror", (e) => errors.push(e.message));
// A console error (a failed request, a 404 favicon) fails the test too.
page.on("console", (m) => { if (m.type() === "error") errors.push("console: " + m.text()); });
page.on("response", (r) => { if (r.status() >= 400) errors.push(`HTTP ${r.status()} ${r.url()}`); });
await page.goto(url);

const waitCount = waitFor(page, fail);
await waitCount("#map .radar", 5, "radar sites");
await waitCount("#map .track", 3, "live tracks");
await waitCount("#biases tbody td.accepted", 5, "accepted estimates");
// Every estimate says what it is relative to: the demo master is GPS-calibrated.
await waitCount("#biases tbody td.absolute", 5, "absolute estimates");
await waitCount("#map .edge", 4, "registration graph edges");
await waitCount("#zoom .raw", 2, "raw plots of the selected target");
await waitCount("#zoom .corrected", 2, "corrected plots of the selected target");
await waitCount("#history polyline", 4, "parameter history charts");
await waitCount("#quality polyline", 2, "quality chart");
// Axes, grid, scale and labels are drawn.
await waitCount("#history .xlabel", 4, "time labels on the history charts");
await waitCount("#history .ylabel", 4, "value labels on the history charts");
await waitCount("#history .now", 4, "the newest value beside each history line");
await waitCount("#quality .xlabel", 1, "time labels on the split chart");
await waitCount("#map .grid", 2, "map grid");
await waitCount("#map .scale", 1, "map scale");
await waitCount("#map .tracklabel", 3, "track labels");
await waitCount("#zoomlegend .dist", 2, "distances of the selected target");
// What the page shows equals the API at the same moment (the demo registers every 2 s,
// so a run may land between the two reads: read again until both are of one run).
const sameAsApi = async () => page.evaluate(async () => {
  const fmt = (v, s, d) => (v === undefined || v === null || s === null) ? "–" : `${v.toFixed(d)} ± ${s.toFixed(d)}`;
  const [b, runs] = await Promise.all([fetch("/api/v1/biases").then(r => r.json()), fetch("/api/v1/runs?limit=500").then(r => r.json())]);
  const rows = [...document.querySelectorAll("#biases tbody tr")].map(tr => [...tr.children].map(td => td.textContent));
  const problems = [];
  for (const e of b.biases) {
    const row = rows.find(r => r[0] === e.radar);
    if (!row) { problems.push(`no row for ${e.radar}`); continue; }
    const shown = e.latest || e;
    const p = shown.integrity && shown.integrity.protection;
    const level = !p ? "–" : p.state === "protected" ? `${p.level_m.toFixed(1)} (σ ${p.sigma_m.toFixed(1)})` : (p.source ? `${p.state}: ${p.source}` : p.state);
    const want = [fmt(e.params.range_offset_m, e.sigma.range_offset_m, 1), fmt(e.params.azimuth_offset_deg, e.sigma.azimuth_offset_deg, 4), String(e.run_id), level];
    const got = [row[4], row[5], row[11], row[12]];
    if (shown.status === "accepted" && !p) problems.push(`${e.radar}: accepted without a protection level`);
    if (JSON.stringify(want) !== JSON.stringify(got)) problems.push(`${e.radar}: page ${got} api ${want}`);
  }
  const split = runs.runs.filter(r => r.split && r.split.corrected_median_m !== null).length;
  const drawn = document.querySelectorAll("#quality polyline")[1]?.getAttribute("points").trim().split(/\s+/).length ?? 0;
  if (split !== drawn) problems.push(`split chart: ${drawn} points drawn, ${split} runs with a split`);
  return problems;
});
let problems = [];
for (let i = 0; i < 20; i++) {
  problems = await sameAsApi();
  if (!problems.length) break;
  await page.waitForTimeout(500);
}
if (problems.length) fail("the page disagrees with the API: " + problems.join("; "));
// The instance's role, as the API gives it at the same moment.
const shown = await page.textContent("#cluster");
const role = await (await fetch(new URL("/api/v1/cluster", url))).json();
if (!shown.includes(role.instance) || !shown.includes(role.role) || !shown.includes(`epoch ${role.epoch}`)) {
  fail(`cluster shown as "${shown}", the API says ${JSON.stringify(role)}`);
}

const before = await page.textContent("#status");
await page.click("#run");
try {
  await page.waitForFunction((b) => /run #\d+: \d+ of 5 accepted/.test(document.querySelector("#status").textContent) && document.querySelector("#status").textContent !== b, before, { timeout: 30_000 });
} catch { fail("run button gave no result"); }
console.log("after click:", await page.textContent("#status"));
// Let the demo converge a little more for a representative picture.
await page.waitForTimeout(4000);
await page.screenshot({ path: shot, fullPage: true });
console.log("screenshot", shot);
if (errors.length) fail("page errors: " + errors.join("; "));
await browser.close();
demo.kill("SIGINT");
console.log("PASS");
process.exit(0);
