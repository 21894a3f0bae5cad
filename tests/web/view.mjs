// Drives the lsgis web viewer in headless Chromium (playwright-core, Debian's chromium) for tests/test_web.py.
// Usage: node view.mjs JOB.json   JOB: {url, node_modules, chromium, out_dir, width, height, clicks: [[x, y]],
//                                      screenshot: optional path of a full-page picture after the clicks,
//                                      view: optional {center, resolution} for it}
// Prints one JSON object: the view's extent and size, the pictures taken, and per click the frames listed.
import {createRequire} from 'node:module';
import fs from 'node:fs';
import path from 'node:path';

const job = JSON.parse(fs.readFileSync(process.argv[2], 'utf8'));
const require = createRequire(path.join(job.node_modules, 'package.json'));
const {chromium} = require('playwright-core');

const userData = fs.mkdtempSync(path.join(job.out_dir, 'chromium-profile-'));
const browser = await chromium.launchPersistentContext(userData, {
  executablePath: job.chromium,
  headless: true,
  viewport: {width: job.width, height: job.height},
  // No GPU here: WebGL (the COG layer) on SwiftShader, which Chromium now wants asked for by name.
  args: ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
    '--disable-background-networking', '--disable-component-update', '--disable-sync',
    '--use-angle=swiftshader', '--enable-unsafe-swiftshader'],
});
const out = {errors: [], clicks: []};
try {
  const page = browser.pages()[0] || await browser.newPage();
  page.on('pageerror', (e) => out.errors.push(String(e)));
  page.on('console', (m) => { if (m.type() === 'error') out.errors.push(m.text()); });
  await page.goto(job.url, {waitUntil: 'load'});
  await page.waitForFunction(() => window.lsgis !== undefined, null, {timeout: 30000});
  // The first view: wait until the COG's header is read (its source 'ready': before that the layer
  // draws nothing and a render still completes), the map has drawn every tile it asked for, and the
  // vectors are in. A render is asked for each time: the first may have completed before this listens.
  await page.evaluate(() => new Promise((resolve, reject) => {
    const {map, layers} = window.lsgis;
    const ready = () => layers.mosaic.getSource().getState() === 'ready' &&
      layers.footprints.getSource().getState() === 'ready' &&
      layers.footprints.getSource().getFeatures().length > 0;
    const check = () => { if (ready()) resolve(); else { map.once('rendercomplete', check); map.render(); } };
    setTimeout(() => reject(new Error('the first view did not complete in 90 s')), 90000);
    map.once('rendercomplete', check);
    map.render();
  }));
  const view = await page.evaluate(() => {
    const {map} = window.lsgis;
    return {extent: map.getView().calculateExtent(map.getSize()), size: map.getSize(),
      resolution: map.getView().getResolution(), position: document.getElementById('crs').textContent,
      scale: document.querySelector('.ol-scale-bar') !== null};
  });
  Object.assign(out, view);
  // The mosaic alone, on a transparent page: what the COG shows, and nothing where it has no pixel.
  const mosaicAlone = (alone) => page.evaluate((hide) => new Promise((resolve) => {
    const {map, layers} = window.lsgis;
    layers.footprints.setVisible(!hide);
    layers.track.setVisible(!hide);
    document.querySelectorAll('.ol-control, .ol-scale-bar, .ol-scale-line').forEach((e) => {
      e.style.display = hide ? 'none' : '';
    });
    document.body.style.background = hide ? 'transparent' : '';
    map.once('rendercomplete', resolve);
    map.render();
  }), alone);
  await mosaicAlone(true);
  out.mosaic_png = path.join(job.out_dir, 'mosaic-view.png');
  await page.locator('#map').screenshot({path: out.mosaic_png, omitBackground: true});
  await mosaicAlone(false);
  // Clicks as a person makes them: the mouse on the map pixel of each coordinate, then the panel read back.
  const box = await page.locator('#map').boundingBox();
  for (const coordinate of job.clicks) {
    const pixel = await page.evaluate((c) => window.lsgis.map.getPixelFromCoordinate(c), coordinate);
    const shown = await page.evaluate(() => window.lsgis.shown);
    await page.mouse.click(box.x + pixel[0], box.y + pixel[1]);
    // singleclick fires once the double-click delay is over: wait for this click's panel.
    await page.waitForFunction((n) => window.lsgis.shown > n, shown);
    await page.waitForFunction(() => [...document.querySelectorAll('#frames img')].every((i) => i.complete));
    const listed = await page.evaluate(() => {
      return {heading: document.querySelector('#frames h2').textContent,
        pointer: document.getElementById('position').textContent,
        frames: [...document.querySelectorAll('#frames .frame')].map((f) => Number(f.dataset.index)),
        thumbs_loaded: [...document.querySelectorAll('#frames img')].filter((i) => i.naturalWidth > 0).length};
    });
    out.clicks.push(listed);
  }
  if (job.screenshot) {
    if (job.view) {
      // Closer than the first view (job.view: {center, resolution}), keeping the click's panel.
      await page.evaluate((v) => new Promise((resolve) => {
        const {map} = window.lsgis;
        map.getView().setCenter(v.center);
        map.getView().setResolution(v.resolution);
        map.once('rendercomplete', resolve);
      }), job.view);
    }
    await page.screenshot({path: job.screenshot});
    out.screenshot = job.screenshot;
  }
} finally {
  await browser.close();
  fs.rmSync(userData, {recursive: true, force: true});
}
console.log(JSON.stringify(out));
