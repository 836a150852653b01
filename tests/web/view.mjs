// Drives the coordinator's live view in headless Chromium for tests/cli/web.rs.
//
//   node view.mjs URL SCREENSHOT.png [TOKEN]
//
// With TOKEN the page must first ask for a token: a wrong one is refused on the page, then
// TOKEN is entered. Then: job 1 is listed, both workers are, a picture of its frame is
// drawn with tiles outlined in two workers' colours, and a screenshot is taken; it prints
// {"ready": ...} and waits for a line on stdin (the test resumes the paused workers), then
// waits until the picture changes and the job is done, and prints {"changed": true}.
import { chromium } from "playwright-core";

const [url, shot, token] = process.argv.slice(2);
const browser = await chromium.launch({
  executablePath: process.env.CHROMIUM || "/usr/bin/chromium",
  args: [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
  ],
});
try {
  const page = await browser.newPage({ viewport: { width: 1280, height: 620 } });
  page.on("pageerror", (e) => console.error("page error:", e.message));
  await page.goto(url);
  if (token) {
    await page.waitForSelector("#login", { state: "visible" });
    await page.fill("#token", "not-a-token-of-this-farm-0123456789abcdef");
    await page.click("#login button");
    await page.waitForFunction(() => /not one of this farm/.test(document.getElementById("login-error").textContent));
    await page.fill("#token", token);
    await page.click("#login button");
  }
  await page.waitForSelector('tr.job[data-job="1"]', { timeout: 30000 });
  await page.waitForFunction(() => Number(document.body.dataset.pictures || 0) >= 1, null, { timeout: 30000 });
  const workers = await page.$$eval("#workers tr", (rows) => rows.map((r) => r.textContent));
  // Distinct opaque colours on the tile outlines: one per worker that traced a tile.
  const colours = await page.evaluate(() => {
    const c = document.getElementById("overlay");
    const d = c.getContext("2d").getImageData(0, 0, c.width, c.height).data;
    const seen = new Set();
    for (let i = 0; i < d.length; i += 4) if (d[i + 3] === 255) seen.add(`${d[i]},${d[i + 1]},${d[i + 2]}`);
    return seen.size;
  });
  const caption = await page.textContent("#caption");
  await page.screenshot({ path: shot });
  const before = await page.evaluate(() => document.getElementById("picture").toDataURL());
  console.log(JSON.stringify({ ready: true, workers, colours, caption }));
  await new Promise((resolve) => process.stdin.once("data", resolve));
  await page.waitForFunction((b) => document.getElementById("picture").toDataURL() !== b, before, {
    timeout: 60000,
  });
  await page.waitForFunction(() => document.body.dataset.state === "done", null, { timeout: 120000 });
  console.log(JSON.stringify({ changed: true }));
} finally {
  await browser.close();
}
