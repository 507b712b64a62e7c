// Open an HTML report in headless Chromium (Debian's) and say what rendered:
//   node render_report.mjs REPORT.html SCREENSHOT.png
// prints JSON: title, images (natural size, loaded), tables, headings.
import { chromium } from "playwright-core";

const [, , page_path, shot] = process.argv;
const browser = await chromium.launch({ executablePath: process.env.CHROMIUM || "/usr/bin/chromium",
                                        args: ["--no-sandbox"] });
try {
  const page = await browser.newPage({ viewport: { width: 1200, height: 900 } });
  const errors = [];
  page.on("pageerror", (e) => errors.push(String(e)));
  await page.goto("file://" + page_path, { waitUntil: "load" });
  const seen = await page.evaluate(() => ({
    title: document.title,
    images: [...document.images].map((i) => ({ alt: i.alt, width: i.naturalWidth, height: i.naturalHeight,
                                                complete: i.complete })),
    tables: document.querySelectorAll("table").length,
    headings: [...document.querySelectorAll("h2")].map((h) => h.textContent),
  }));
  await page.screenshot({ path: shot, fullPage: true });
  console.log(JSON.stringify({ ...seen, errors }));
} finally {
  await browser.close();
}
