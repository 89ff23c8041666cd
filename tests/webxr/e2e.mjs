// End-to-end driver: the real WebXR page in headless Chromium (Debian's package, by its path; no
// browser is ever downloaded), with Meta's IWER emulating a Quest 3 injected as an init script
// (test-only: the page itself never loads it). It starts the immersive session, presses A to
// start the episode, engages the right grip, moves the right controller 10 cm forward, releases,
// and presses A to save. Results (what the page saw) go to the JSON file given as argv[3].
//
//   node e2e.mjs https://localhost:PORT/ out.json
//
// Environment: CHROMIUM (default /usr/bin/chromium). Every host but localhost/127.0.0.1 is
// unresolvable in the browser (--host-resolver-rules), and requests elsewhere are aborted.

import fs from 'node:fs';
import path from 'node:path';
import { fileURLToPath } from 'node:url';
import { checkLocal, launch, logger, sleep } from './browser.mjs';

const HERE = path.dirname(fileURLToPath(import.meta.url));
const [url, outPath] = process.argv.slice(2);
if (!url || !outPath) {
  console.error('usage: node e2e.mjs PAGE_URL OUT_JSON');
  process.exit(2);
}
checkLocal(url);

const MOVE_M = 0.10;
const log = logger('e2e');

const iwer = fs.readFileSync(path.join(HERE, 'node_modules/iwer/build/iwer.min.js'), 'utf8');
const setup = `
  (() => {
    const dev = new IWER.XRDevice(IWER.metaQuest3);
    dev.installRuntime({ forceInstall: true }); // over Chromium's own (device-less) navigator.xr
    dev.controllers.left.position.set(-0.2, 1.1, -0.35);
    dev.controllers.right.position.set(0.2, 1.1, -0.35);
    // IWER marks every space it makes as emulated; a Quest 3 that sees its controllers reports
    // emulatedPosition false for their grip spaces, so the emulated headset says the same.
    for (const h of ['left', 'right']) {
      dev.controllers[h].inputSource.gripSpace[IWER.P_SPACE].emulated = false;
    }
    window.__iwer = dev;
  })();`;

const result = { ok: false, steps: [] };
let browser;
try {
  browser = await launch();
  const { context } = browser;
  await context.addInitScript({ content: `${iwer}\n${setup}` });
  const page = context.pages()[0] || (await context.newPage());
  page.on('console', (m) => { if (m.type() === 'error' || m.type() === 'warning') log('page', m.type(), m.text()); });
  page.on('pageerror', (e) => log('page error', e.message));

  const step = (name) => { result.steps.push(name); log(name); };
  const waitFor = (fn, arg, timeout = 20000) => page.waitForFunction(fn, arg, { timeout, polling: 50 });
  const button = (hand, id, v) => page.evaluate(([h, b, val]) => {
    window.__iwer.controllers[h].updateButtonValue(b, val);
  }, [hand, id, v]);
  const tap = async (hand, id) => { await button(hand, id, 1); await sleep(250); await button(hand, id, 0); };

  await page.goto(url, { waitUntil: 'load' });
  step('page loaded');
  await waitFor(() => !document.getElementById('enter-vr').disabled);
  await page.click('#enter-vr');
  await waitFor(() => window.teleop.mode === 'immersive-vr' && window.teleop.sent > 30);
  step('immersive session running, frames flowing');
  await waitFor(() => window.teleop.status && window.teleop.status.episode.state === 'waiting', undefined, 60000);
  step('episode waiting for A');
  await tap('right', 'a-button');
  await waitFor(() => window.teleop.status.episode.state === 'running', undefined, 30000);
  step('episode running');
  await sleep(600);
  await button('right', 'squeeze', 1);
  await waitFor(() => window.teleop.status.engaged[1] === true);
  await waitFor(() => window.teleop.haptics.engage >= 1);
  // The pulse reached the emulated controller's actuator (IWER keeps the last one).
  result.last_pulse = await page.evaluate(() => {
    const gp = window.__iwer.controllers.right.inputSource.gamepad;
    return gp.hapticActuators[0][IWER.P_GAMEPAD].lastPulse;
  });
  step('right grip engaged');
  // 10 cm forward (WebXR -z) over 1 s, then hold still while the arm settles.
  await page.evaluate(async (dist) => {
    const c = window.__iwer.controllers.right;
    const z0 = c.position.z;
    const t0 = performance.now();
    await new Promise((resolve) => {
      const stepMove = () => {
        const a = Math.min(1, (performance.now() - t0) / 1000);
        c.position.set(c.position.x, c.position.y, z0 - dist * a);
        if (a < 1) setTimeout(stepMove, 10); else resolve();
      };
      stepMove();
    });
  }, MOVE_M);
  step('moved 10 cm');
  await sleep(1500);
  await button('right', 'squeeze', 0);
  await waitFor(() => window.teleop.status.engaged[1] === false);
  step('grip released');
  await sleep(500);
  await tap('right', 'a-button');
  await waitFor(() => {
    const s = window.teleop.status;
    return (s && s.episode.state === 'ended') || /finished/.test(document.getElementById('conn').textContent);
  }, undefined, 30000);
  step('episode saved');
  result.page = await page.evaluate(() => ({
    sent: window.teleop.sent,
    skipped: window.teleop.skipped,
    haptics: window.teleop.haptics,
    status: window.teleop.status,
    pageRttMs: window.teleop.pageRttMs,
    latencyText: document.getElementById('latency').textContent,
    episodeText: document.getElementById('episode').textContent,
    connText: document.getElementById('conn').textContent,
  }));
  result.ok = true;
} catch (err) {
  result.error = String(err && err.stack ? err.stack : err);
  log('FAILED', result.error);
} finally {
  if (browser) await browser.close();
  fs.writeFileSync(outPath, JSON.stringify(result, null, 2));
}
process.exit(result.ok ? 0 : 1);
