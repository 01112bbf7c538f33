// Debian's headless Chromium as the browser tests start it (no browser download; the
// flags keep it off the network this machine does not have), and the wait they share.
import { mkdtempSync } from "node:fs";
import { tmpdir } from "node:os";
import { join } from "node:path";
import { chromium } from "playwright-core";

export const launch = (width) => chromium.launchPersistentContext(mkdtempSync(join(tmpdir(), "chromium-")), {
  executablePath: "/usr/bin/chromium",
  headless: true,
  viewport: { width, height: 900 },
  args: ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
    "--disable-component-update", "--disable-sync"],
});

// Waits until `selector` matches at least `atLeast` elements, or calls `fail`.
export const waitCount = (page, fail) => async (selector, atLeast, what) => {
  try {
    await page.waitForFunction(([s, n]) => document.querySelectorAll(s).length >= n, [selector, atLeast], { timeout: 60_000 });
  } catch { fail(`${what}: fewer than ${atLeast} of ${selector}`); }
};
