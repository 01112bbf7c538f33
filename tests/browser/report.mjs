// The registration report in a real browser: opens the HTML file `gridlock report`
// wrote, fails on any page or console error, checks that its figures are there, and
// saves a screenshot.
// Usage: node tests/browser/report.mjs REPORT.html [screenshot.png]
import { tmpdir } from "node:os";
import { join, resolve } from "node:path";
import { pathToFileURL } from "node:url";
import { launch } from "./chromium.mjs";

const file = process.argv[2];
const shot = process.argv[3] || join(tmpdir(), "gridlock-report.png");
const fail = (msg) => { console.error("FAIL: " + msg); process.exit(1); };
if (!file) fail("usage: report.mjs REPORT.html [screenshot.png]");

const browser = await launch(1280);
const page = await browser.newPage();
const errors = [];
page.on("pageerror", (e) => errors.push(e.message));
page.on("console", (m) => { if (m.type() === "error") errors.push("console: " + m.text()); });
page.on("requestfailed", (r) => errors.push("request failed: " + r.url()));
await page.goto(pathToFileURL(resolve(file)).href);
const count = (s) => page.evaluate((s) => document.querySelectorAll(s).length, s);
// The five-radar report CI writes: one row per radar where the report has one per
// radar (exactly), and per radar at least one link, residual chart and history chart.
const radars = 5;
const exactly = [["#map svg", 1], ["#estimates tbody tr", radars], ["#radar-integrity tbody tr", radars]];
const atLeast = [
  ["#links tbody tr", radars - 1], ["figure.history svg", radars], ["#map svg text", radars],
  ["#residuals tbody tr", radars - 1], ["figure.residuals svg", radars - 1],
];
for (const [selector, want] of exactly) {
  const n = await count(selector);
  if (n !== want) fail(`${selector}: ${n}, expected ${want}`);
}
for (const [selector, want] of atLeast) {
  const n = await count(selector);
  if (n < want) fail(`${selector}: ${n}, expected at least ${want}`);
}
await page.screenshot({ path: shot, fullPage: true });
console.log("screenshot", shot);
if (errors.length) fail("page errors: " + errors.join("; "));
await browser.close();
console.log("PASS");
