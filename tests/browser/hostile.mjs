// The dashboard with a hostile radar id: a config whose radar B is named with markup that
// would run script if inserted as HTML. The service is fed the five-radar scenario under
// that name and registered; the page must render every name as text: no element from the
// name appears, no script runs, no page error.
// Usage: node tests/browser/hostile.mjs
import { mkdtempSync, readFileSync, writeFileSync } from "node:fs";
import { tmpdir } from "node:os";
import { join } from "node:path";
import { launch, waitCount as waitFor } from "./chromium.mjs";
import { registered } from "./service.mjs";

const HOSTILE = `<img src=x onerror="window.__pwned=1">B`;
const dir = mkdtempSync(join(tmpdir(), "gridlock-hostile-"));
const config = join(dir, "hostile.toml");
writeFileSync(config, readFileSync("config/scenarios/five-radar.toml", "utf8").replaceAll(`id = "B"`, `id = '${HOSTILE}'`));

const { fail, http, server } = await registered(config, dir, {});

const browser = await launch(1500);
const page = await browser.newPage();
const errors = [];
page.on("pageerror", (e) => errors.push(e.message));
// The markup's <img src=x> would be fetched (a 404) were it ever inserted.
page.on("request", (r) => { if (new URL(r.url()).pathname === "/x") errors.push("the hostile markup was loaded: " + r.url()); });
await page.goto(`http://${http}/`);
const waitCount = waitFor(page, fail);
await waitCount("#map .radar", 5, "radar sites");
await waitCount("#biases tbody tr", 5, "estimate rows");
await waitCount("#zoomlegend .dist", 2, "distances of the selected target");
const found = await page.evaluate((name) => ({
  pwned: window.__pwned === 1,
  images: document.querySelectorAll("img").length,
  asText: [...document.querySelectorAll("#biases tbody tr td:first-child")].some((td) => td.textContent === name),
}), HOSTILE);
if (found.pwned) fail("the hostile radar id ran script");
if (found.images) fail(`${found.images} <img> element(s) from the hostile radar id`);
if (!found.asText) fail("the hostile radar id is not shown as text in the estimates");
if (errors.length) fail("page errors: " + errors.join("; "));
await browser.close();
server.kill("SIGINT");
console.log("PASS: the hostile radar id is shown as text");
process.exit(0);
