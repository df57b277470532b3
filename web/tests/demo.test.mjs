// The demo in a real headless Chromium: loads without console errors, tracks the circle with
// MN-MD3+BC, switches arm and controllers, survives a corrupt policy file, and leaves a
// screenshot. Run by tests/run.sh (`node --test web/tests/`).
import { test, before, after } from 'node:test';
import assert from 'node:assert/strict';
import { spawn } from 'node:child_process';
import { fileURLToPath } from 'node:url';
import path from 'node:path';
import fs from 'node:fs';
import net from 'node:net';
import { chromium } from 'playwright-core';

const here = path.dirname(fileURLToPath(import.meta.url));
const repo = path.resolve(here, '..', '..');
const visorBin = process.env.VISOR_BIN || path.join(repo, 'target', 'debug', 'visor');
// Documented threshold: MN-MD3+BC's mean error over the last 50 of 400 circle steps on the
// puma560, with the bundled policy (1.26 ± 0.18 over the full circle in `visor reproduce`, 0.80
// over those 50 steps in the page).
const CIRCLE_THRESHOLD = 4;

let server, browser, page, port;
const consoleErrors = [];

function freePort() {
  return new Promise((resolve) => {
    const s = net.createServer();
    s.listen(0, '127.0.0.1', () => { const p = s.address().port; s.close(() => resolve(p)); });
  });
}

before(async () => {
  port = await freePort();
  server = spawn(visorBin, ['serve', '--port', String(port), '--dir', path.join(repo, 'web')], { stdio: ['ignore', 'pipe', 'inherit'] });
  await new Promise((resolve, reject) => {
    server.stdout.on('data', (d) => { if (String(d).includes('serving')) resolve(); });
    server.on('exit', (c) => reject(new Error(`visor serve exited with ${c}`)));
    setTimeout(() => reject(new Error('visor serve did not start in 10 s')), 10000);
  });
  browser = await chromium.launch({
    executablePath: process.env.CHROMIUM || '/usr/bin/chromium',
    args: ['--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run', '--disable-background-networking',
      '--disable-component-update', '--disable-sync'],
  });
  page = await browser.newPage({ viewport: { width: 1340, height: 900 } });
  page.on('console', (m) => { if (m.type() === 'error') consoleErrors.push(m.text()); });
  page.on('pageerror', (e) => consoleErrors.push(String(e)));
  await page.goto(`http://127.0.0.1:${port}/`);
  await page.waitForFunction(() => window.visor && window.visor.ready, null, { timeout: 20000 });
});

after(async () => {
  if (browser) await browser.close();
  if (server) server.kill();
});

async function pause() {
  await page.evaluate(() => { window.visor.state.playing = false; });
}

async function row(key) {
  return page.evaluate((k) => {
    window.visor.draw();
    const tr = document.querySelector(`#stats tr[data-key="${k}"]`);
    return tr ? { mean: +tr.querySelector('.mean').textContent, recent: +tr.querySelector('.recent').textContent } : null;
  }, key);
}

test('the page loads with no console errors', async () => {
  assert.equal(await page.title(), 'visor — uncalibrated visual servoing in the browser');
  const names = await page.evaluate(() => window.visor.state.demo.controller_names());
  assert.deepEqual(names, ['MN-MD3+BC', 'TD3+BC', 'MFAC', 'IBVS (calibrated)']);
  assert.deepEqual(consoleErrors, []);
});

test('MN-MD3+BC tracks the circle below the documented threshold', async () => {
  await pause();
  await page.selectOption('#experiment', 'circle');
  await page.evaluate(() => { window.visor.state.demo.reset(); window.visor.stepN(400); });
  const mn = await row('mnmd3bc');
  const mfac = await row('mfac');
  console.log(`bundled policy: circle error (last 50 steps) ${mn.recent}, MFAC ${mfac.recent}`);
  assert.ok(mn.recent < CIRCLE_THRESHOLD, `MN-MD3+BC recent error ${mn.recent}`);
  assert.ok(mn.recent < mfac.recent, `MN-MD3+BC ${mn.recent} should beat MFAC ${mfac.recent}`);
  const us = await page.evaluate(() => window.visor.state.stepMicros);
  assert.ok(us > 0 && Number.isFinite(us));
  // The 50 µs budget is a benchmark figure (README), not asserted here: CI machines are noisy.
  const shown = await page.textContent('#timing');
  assert.match(shown, /µs per controller/);
});

test('switching arm and controllers works', async () => {
  await page.selectOption('#arm', 'wpr1');
  await page.waitForFunction(() => window.visor.state.demo.arm() === 'wpr1');
  await page.uncheck('#ctrls input[value="td3bc"]');
  const keys = await page.evaluate(() => window.visor.state.demo.controller_keys());
  assert.deepEqual(keys, ['mnmd3bc', 'mfac', 'ibvs']);
  await page.evaluate(() => window.visor.stepN(50));
  const j = await page.evaluate(() => window.visor.state.demo.joint_points(0).length);
  assert.equal(j, (6 + 2) * 3, 'six-joint arm: base, six frames, tool point');
  await page.selectOption('#arm', 'puma560');
  await page.waitForFunction(() => window.visor.state.demo.arm() === 'puma560');
  await page.check('#ctrls input[value="td3bc"]');
  assert.deepEqual(consoleErrors, []);
});

test('a corrupt policy file shows an error and the demo keeps running', async () => {
  const bad = path.join(here, 'corrupt.safetensors');
  fs.writeFileSync(bad, Buffer.from('this is not a safetensors file'));
  const before = await page.evaluate(() => window.visor.state.demo.steps());
  await page.setInputFiles('#policyfile', bad);
  await page.waitForSelector('#error:not([hidden])');
  const msg = await page.textContent('#error');
  assert.match(msg, /corrupt\.safetensors/);
  assert.match(msg, /keeps the previous policy/);
  await page.evaluate(() => window.visor.stepN(20));
  const after = await page.evaluate(() => window.visor.state.demo.steps());
  assert.ok(after >= before + 20);
  const names = await page.evaluate(() => window.visor.state.demo.controller_names());
  assert.ok(names.includes('MN-MD3+BC'));
  fs.unlinkSync(bad);
});

test('a screenshot is saved', async () => {
  await page.evaluate(() => { window.visor.state.demo.reset(); window.visor.stepN(150); window.visor.draw(); });
  const out = path.join(here, 'screenshot.png');
  await page.screenshot({ path: out, fullPage: true });
  assert.ok(fs.statSync(out).size > 20000);
});

test('a policy trained in the page replaces MN-MD3+BC and runs', async () => {
  await page.selectOption('#experiment', 'circle');
  await page.evaluate(() => { window.visor.state.playing = true; });
  await page.click('#trainhere');
  await page.waitForFunction(() => window.visor.state.trainedHere === true, null, { timeout: 240000 });
  const info = await page.textContent('#policyinfo');
  assert.match(info, /trained-in-this-page/);
  await pause();
  await page.evaluate(() => { window.visor.state.demo.reset(); window.visor.stepN(300); });
  const mn = await row('mnmd3bc');
  assert.ok(Number.isFinite(mn.recent), `error ${mn.recent}`);
  console.log(`policy trained in the page: circle error (last 50 steps) ${mn.recent}`);
  // A fifth of the full training (20,000 steps, 12,800 recorded): it tracks, if not as well as
  // the bundled policy (3.4 px here, against 157 with the earlier 16 walks of 800 steps).
  assert.ok(mn.recent < 15, `policy trained in the page: circle error ${mn.recent}`);
  assert.deepEqual(consoleErrors, []);
});
