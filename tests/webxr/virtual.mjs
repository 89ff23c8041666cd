// The page in a browser without WebXR (navigator.xr removed by an init script): it must say so
// and offer the virtual controller. The driver selects the right hand, toggles grip on, drags the
// hand 50 px right and 25 px up in the pad (10 cm and 5 cm at 2 mm/px), scrolls one notch away
// from the operator (1 cm), taps A and toggles grip off. Results go to argv[3].
//
//   node virtual.mjs https://localhost:PORT/ out.json

import fs from 'node:fs';
import { checkLocal, launch, logger, sleep } from './browser.mjs';

const [url, outPath] = process.argv.slice(2);
if (!url || !outPath) {
  console.error('usage: node virtual.mjs PAGE_URL OUT_JSON');
  process.exit(2);
}
checkLocal(url);
const log = logger('virtual');

const result = { ok: false, steps: [] };
let browser;
try {
  browser = await launch();
  const { context } = browser;
  await context.addInitScript({
    content: "Object.defineProperty(Navigator.prototype, 'xr', { get: () => undefined, configurable: true });",
  });
  const page = context.pages()[0] || (await context.newPage());
  await page.setViewportSize({ width: 800, height: 700 });
  page.on('pageerror', (e) => log('page error', e.message));
  const step = (name) => { result.steps.push(name); log(name); };
  const waitFor = (fn, timeout = 20000) => page.waitForFunction(fn, undefined, { timeout, polling: 50 });

  await page.goto(url, { waitUntil: 'load' });
  await waitFor(() => !document.getElementById('virtual').hidden && window.teleop.sent > 20);
  result.support_text = await page.textContent('#xr-support');
  step('virtual controller running');
  await page.keyboard.press('2');
  await page.keyboard.press('g');
  await sleep(300);
  const box = await page.locator('#pad').boundingBox();
  const scale = 480 / box.width; // canvas px per CSS px
  const cx = box.x + box.width / 2;
  const cy = box.y + box.height / 2;
  await page.mouse.move(cx, cy);
  await page.mouse.down();
  for (let i = 1; i <= 10; i += 1) {
    await page.mouse.move(cx + (50 / scale) * (i / 10), cy - (25 / scale) * (i / 10));
    await sleep(20);
  }
  await page.mouse.up();
  await page.mouse.wheel(0, -100); // away from the operator: WebXR -z
  await sleep(300);
  step('dragged');
  await page.keyboard.press('a');
  await sleep(300);
  await page.keyboard.press('g');
  await sleep(300);
  step('released');
  result.page = await page.evaluate(() => ({
    sent: window.teleop.sent,
    right: window.teleopVirtual.hands.right.p,
    vstate: document.getElementById('vstate').textContent,
    conn: document.getElementById('conn').textContent,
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
