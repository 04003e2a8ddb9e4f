// Opens run logs in the Foxglove Studio 1.48 web app under headless Chromium and reports what the app shows.
//
//   node studio.mjs --out DIR --layout LAYOUT.json RUN.mcap [RUN2.mcap ...]
//
// Serves the prebuilt app (@foxglove/studio-base 1.48.0's bundle, React 17, tests/viewer/app/) and the logs
// (with HTTP range requests, as the app's remote-file source needs) on 127.0.0.1, opens each log through the
// app's deep link (?ds=remote-file&ds.url=...), imports LAYOUT.json through the app's own "Import layout" button
// (the browser's file picker answered with the file), waits until the data has loaded, and writes to DIR:
// a screenshot of the whole window and one of each panel, and report.json: per log the app's problem list, the
// errors the 3-D panel's settings show, the browser console's errors and failed requests, and each panel's title,
// text and rectangle (with its screenshot's file).

import { createReadStream } from "node:fs";
import { readFile, stat, writeFile, mkdir } from "node:fs/promises";
import http from "node:http";
import path from "node:path";
import { fileURLToPath } from "node:url";

import puppeteer from "puppeteer-core";

const HERE = path.dirname(fileURLToPath(import.meta.url));
const MODULES = path.join(HERE, "node_modules");
const ROUTES = {
  "/studio/": path.join(MODULES, "@foxglove/studio-base/assets"),
  "/vendor/react/": path.join(MODULES, "react"),
  "/vendor/react-dom/": path.join(MODULES, "react-dom"),
  "/": path.join(HERE, "app"),
};
const TYPES = { ".js": "text/javascript", ".html": "text/html", ".wasm": "application/wasm", ".json": "application/json",
                ".png": "image/png", ".ttf": "font/ttf", ".mcap": "application/octet-stream", ".map": "application/json" };
const CHROMIUM = process.env.CHROMIUM ?? "/usr/bin/chromium";
const LOAD_TIMEOUT_MS = 120_000;
const SETTLE_MS = 6000; // after the time range is known: the panels' first frames (WebGL through SwiftShader)
const started = Date.now();
const phase = (what) => process.stderr.write(`studio.mjs: ${((Date.now() - started) / 1000).toFixed(1)} s: ${what}\n`);

function args() {
  const out = { logs: [] };
  const argv = process.argv.slice(2);
  for (let i = 0; i < argv.length; i++) {
    if (argv[i] === "--out") out.dir = argv[++i];
    else if (argv[i] === "--layout") out.layout = argv[++i];
    else out.logs.push(argv[i]);
  }
  if (!out.dir || !out.layout || out.logs.length === 0) {
    throw new Error("usage: node studio.mjs --out DIR --layout LAYOUT.json RUN.mcap [RUN2.mcap ...]");
  }
  return out;
}

async function serveFile(file, request, response, cacheable) {
  let info;
  try {
    info = await stat(file);
  } catch {
    response.writeHead(404).end();
    return;
  }
  if (!info.isFile()) {
    response.writeHead(404).end();
    return;
  }
  // the app's files may be cached (the browser then reuses its compiled code across the logs); the logs may not
  const headers = { "content-type": TYPES[path.extname(file)] ?? "application/octet-stream", "accept-ranges": "bytes",
                    "cache-control": cacheable ? "max-age=3600" : "no-store" };
  const range = /^bytes=(\d+)-(\d*)$/.exec(request.headers.range ?? "");
  let start = 0;
  let end = info.size - 1;
  let status = 200;
  if (range) {
    start = Number(range[1]);
    end = range[2] ? Math.min(Number(range[2]), info.size - 1) : info.size - 1;
    if (start > end) {
      response.writeHead(416, { "content-range": `bytes */${info.size}` }).end();
      return;
    }
    status = 206;
    headers["content-range"] = `bytes ${start}-${end}/${info.size}`;
  }
  headers["content-length"] = String(end - start + 1);
  response.writeHead(status, headers);
  if (request.method === "HEAD") {
    response.end();
    return;
  }
  const stream = createReadStream(file, { start, end });
  stream.on("error", () => response.destroy());
  response.on("close", () => stream.destroy()); // the app aborts its first (size) request after the headers
  stream.pipe(response);
}

function startServer(logs) {
  const server = http.createServer((request, response) => {
    const url = new URL(request.url, "http://127.0.0.1");
    const logMatch = /^\/logs\/(\d+)\//.exec(url.pathname);
    if (logMatch) {
      void serveFile(logs[Number(logMatch[1])], request, response, false);
      return;
    }
    const pathname = url.pathname === "/" ? "/index.html" : decodeURIComponent(url.pathname);
    for (const [prefix, root] of Object.entries(ROUTES)) {
      if (pathname.startsWith(prefix)) {
        const file = path.join(root, pathname.slice(prefix.length));
        if (!file.startsWith(root)) break;
        void serveFile(file, request, response, !file.endsWith(".html"));
        return;
      }
    }
    response.writeHead(404).end();
  });
  return new Promise((resolve) => server.listen(0, "127.0.0.1", () => resolve(server)));
}

async function clickByText(page, selector, text) {
  const handles = await page.$$(selector);
  for (const handle of handles) {
    const content = await handle.evaluate((el) => el.textContent ?? "");
    if (content.trim().startsWith(text)) {
      await handle.click();
      return true;
    }
  }
  return false;
}

async function openLog(browser, port, index, logPath, layoutText, dir) {
  phase(`opening ${logPath}`);
  const page = await browser.newPage(); // one browser context: the app's cached files are shared, its state is not kept
  // (settings and layouts live in the page's memory, tests/viewer/app/main.js)
  await page.setViewport({ width: 1600, height: 1000 });
  const consoleErrors = [];
  page.on("console", (message) => {
    if (message.type() === "error") consoleErrors.push(message.text());
  });
  page.on("pageerror", (error) => consoleErrors.push(`page error: ${error.message}`));
  const failedRequests = [];
  page.on("response", (response) => {
    if (response.status() >= 400) failedRequests.push(`${response.status()} ${response.url()}`);
  });
  // the app's "Import layout" asks the browser's file picker for a .json file: answer with the layout
  await page.evaluateOnNewDocument((text) => {
    window.showOpenFilePicker = async () => [
      { kind: "file", name: "microservo.foxglove-layout.json",
        getFile: async () => new File([text], "microservo.foxglove-layout.json", { type: "application/json" }) },
    ];
  }, layoutText);
  const name = path.basename(logPath);
  const logUrl = `http://127.0.0.1:${port}/logs/${index}/${encodeURIComponent(name)}`;
  await page.goto(`http://127.0.0.1:${port}/?ds=remote-file&ds.url=${encodeURIComponent(logUrl)}`, { waitUntil: "load", timeout: LOAD_TIMEOUT_MS });

  // import the layout through the app's Layouts sidebar (its tabs carry data-sidebar-key)
  const layoutsButton = await page.waitForSelector('[data-sidebar-key="layouts"]', { timeout: LOAD_TIMEOUT_MS });
  phase("app shown");
  // the sidebar may open with the Layouts view shown or not: a click toggles it
  let importButton = await page.waitForSelector('button[aria-label="Import layout"]', { visible: true, timeout: 3000 }).catch(() => null);
  for (let attempt = 0; !importButton && attempt < 2; attempt++) {
    await layoutsButton.click();
    importButton = await page.waitForSelector('button[aria-label="Import layout"]', { visible: true, timeout: 5000 }).catch(() => null);
  }
  if (!importButton) throw new Error(`${logPath}: the app shows no "Import layout" button`);
  await importButton.click();
  await page.waitForFunction(() => document.querySelectorAll(".mosaic-window").length >= 5, { timeout: LOAD_TIMEOUT_MS });
  phase("layout imported");

  // the data: wait until the app knows the log's time range and the panels have had time to draw
  // (the playback bar's clock, an input field, shows the current time once the log's time range is known)
  await page.waitForFunction(() => [...document.querySelectorAll("input")].some((i) => /\d+:\d{2}:\d{2}\.\d{3}/.test(i.value)),
                             { timeout: LOAD_TIMEOUT_MS });
  phase("time range known");
  await new Promise((resolve) => setTimeout(resolve, SETTLE_MS));

  const panels = await page.$$eval(".mosaic-window", (windows) =>
    windows.map((w) => {
      const r = w.getBoundingClientRect();
      return { title: w.innerText.split("\n")[0].trim(), x: r.x, y: r.y, width: r.width, height: r.height, text: w.innerText.slice(0, 400) };
    }),
  );
  const stem = path.join(dir, `${index}-${name.replace(/\.mcap$/, "")}`);
  await page.screenshot({ path: `${stem}.png` });
  for (const [k, p] of panels.entries()) {
    p.png = `${stem}-panel${k}.png`;
    await page.screenshot({ path: p.png, clip: { x: p.x, y: p.y, width: p.width, height: p.height } });
  }

  // the app's problem list (left sidebar, data source: Problems tab)
  await (await page.$('[data-sidebar-key="connection"]')).click();
  await clickByText(page, '[role="tab"]', "Problems");
  await new Promise((resolve) => setTimeout(resolve, 1000));
  const problemsText = await page.$$eval('[role="tabpanel"], [class*="tabContent"]', (els) => els.map((e) => e.innerText).join("\n"))
    .catch(() => "");
  const sourceText = await page.evaluate(() => document.body.innerText); // the data source's start and end times
  await page.screenshot({ path: `${stem}-problems.png` });

  // the 3-D panel's own errors (e.g. 'Frame "world" not found'): its settings tree, shown when it is selected
  const threeDee = panels.findIndex((p) => p.text.includes("scene (mm)") || p.title.includes("scene"));
  let settingsText = "";
  if (threeDee >= 0) {
    const p = panels[threeDee];
    await page.mouse.click(p.x + p.width / 2, p.y + p.height / 2);
    await (await page.$('[data-sidebar-key="panel-settings"]')).click();
    await new Promise((resolve) => setTimeout(resolve, 1500));
    settingsText = await page.evaluate(() => document.body.innerText);
    await page.screenshot({ path: `${stem}-settings.png` });
  }
  // error icons of the settings tree carry their message as a tooltip: title / aria-label attributes
  phase("checked");
  const labels = await page.evaluate(() =>
    [...document.querySelectorAll("[title], [aria-label]")].map((e) => e.getAttribute("title") ?? e.getAttribute("aria-label")));
  await page.close();
  return { log: logPath, panels, problemsText, sourceText, settingsText, labels, consoleErrors, failedRequests, screenshot: `${stem}.png` };
}

async function main() {
  const { dir, layout, logs } = args();
  await mkdir(dir, { recursive: true });
  const layoutText = await readFile(layout, "utf8");
  const server = await startServer(logs);
  const port = server.address().port;
  const browser = await puppeteer.launch({
    executablePath: CHROMIUM,
    headless: true,
    args: ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-dev-shm-usage",
           "--enable-unsafe-swiftshader", "--use-angle=swiftshader", "--no-first-run", "--no-default-browser-check",
           "--disable-extensions", "--disable-component-update", "--disable-sync", "--metrics-recording-only",
           "--window-size=1600,1000"],
  });
  try {
    const results = [];
    for (const [index, log] of logs.entries()) {
      results.push(await openLog(browser, port, index, path.resolve(log), layoutText, dir));
    }
    const report = { chromium: await browser.version(), studio: JSON.parse(await readFile(path.join(MODULES, "@foxglove/studio-base/package.json"), "utf8")).version, results };
    await writeFile(path.join(dir, "report.json"), JSON.stringify(report, null, 1));
    process.stdout.write(JSON.stringify(report) + "\n");
  } finally {
    await browser.close();
    server.close();
  }
}

main().catch((error) => {
  process.stderr.write(`studio.mjs: ${error.stack ?? error}\n`);
  process.exit(1);
});
