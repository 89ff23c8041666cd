// Shared by the browser drivers: Debian's chromium, headless, by its executable path (nothing
// downloads a browser), a fresh profile, and no network but localhost.

import { chromium } from 'playwright-core';
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';

export const LOCAL_HOSTS = ['localhost', '127.0.0.1'];

export function checkLocal(url) {
  const host = new URL(url).hostname;
  if (!LOCAL_HOSTS.includes(host)) {
    console.error(`refusing to open ${url}: these drivers only talk to localhost`);
    process.exit(2);
  }
}

export async function launch() {
  const userDir = fs.mkdtempSync(path.join(os.tmpdir(), 'g1-webxr-chromium-'));
  const context = await chromium.launchPersistentContext(userDir, {
    executablePath: process.env.CHROMIUM || '/usr/bin/chromium',
    headless: true,
    ignoreHTTPSErrors: true, // the server's self-signed certificate
    args: [
      '--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
      '--disable-background-networking', '--disable-component-update', '--disable-sync',
      '--enable-unsafe-swiftshader', // software WebGL (trusted local test content only)
      '--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE localhost, EXCLUDE 127.0.0.1',
    ],
    viewport: { width: 320, height: 240 }, // small: IWER draws at the window size, in software GL
  });
  await context.route('**/*', (route) => {
    const h = new URL(route.request().url()).hostname;
    return LOCAL_HOSTS.includes(h) ? route.continue() : route.abort();
  });
  const close = async () => {
    await context.close().catch(() => {});
    fs.rmSync(userDir, { recursive: true, force: true });
  };
  return { context, close };
}

export const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
export const logger = (tag) => (...a) => console.log(`[${tag} ${(performance.now() / 1000).toFixed(2)} s]`, ...a);
