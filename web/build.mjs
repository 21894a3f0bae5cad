// Bundle main.js + style.css into lsgis/products/web_assets (one minified JS and CSS), with the licence of every
// package bundled, and BUILD.json recording the digest of the sources (tests/test_web.py checks it).
// Usage: node web/build.mjs NODE_MODULES_PARENT   (the folder where `npm ci` ran: mk/web.mk)
import {createRequire} from 'node:module';
import {createHash} from 'node:crypto';
import fs from 'node:fs';
import path from 'node:path';
import {fileURLToPath} from 'node:url';

const webDir = path.dirname(fileURLToPath(import.meta.url));
const cacheDir = path.resolve(process.argv[2] || path.join(webDir, '..', '.cache', 'web'));
const outDir = path.join(webDir, '..', 'lsgis', 'products', 'web_assets');
const require = createRequire(path.join(cacheDir, 'package.json'));
const esbuild = require('esbuild');

const result = await esbuild.build({
  entryPoints: [path.join(webDir, 'main.js')],
  bundle: true,
  minify: true,
  format: 'iife',
  target: 'es2020',
  legalComments: 'none',
  nodePaths: [path.join(cacheDir, 'node_modules')],
  outfile: path.join(outDir, 'lsgis-web.js'),
  metafile: true,
  logLevel: 'warning',
});

// Every package whose code is in the bundle, with its licence text (read from its own folder).
const packages = new Map();
for (const output of Object.values(result.metafile.outputs)) {
  for (const input of Object.keys(output.inputs)) {
    const m = input.match(/node_modules\/((?:@[^/]+\/)?[^/]+)\//);
    if (m) packages.set(m[1], path.join(cacheDir, 'node_modules', m[1]));
  }
}
let notices = 'Third-party software in lsgis-web.js and lsgis-web.css (bundled by esbuild from the npm registry)\n';
for (const [name, dir] of [...packages].sort()) {
  const meta = JSON.parse(fs.readFileSync(path.join(dir, 'package.json'), 'utf8'));
  const file = fs.readdirSync(dir).find((f) => /^(licen[cs]e|copying)(\.|$)/i.test(f));
  let text = file && fs.readFileSync(path.join(dir, file), 'utf8');
  if (!text) {
    // No licence file (lerc): the licence comment at the head of its main file, as the package ships it.
    const source = fs.readFileSync(path.join(dir, meta.main || 'index.js'), 'utf8');
    const head = [...source.matchAll(/\/\*[\s\S]*?\*\//g)].map((m) => m[0]).find((c) => /licen[cs]e/i.test(c));
    if (!head) throw new Error(`${name}: no licence text in the package`);
    text = head;
  }
  notices += `\n${'='.repeat(78)}\n${name} ${meta.version} (${meta.license})\n${'='.repeat(78)}\n\n`;
  notices += text.trim() + '\n';
}
fs.writeFileSync(path.join(outDir, 'THIRD-PARTY-LICENSES.txt'), notices);

// The same digest as lsgis.web.assets_digest: name NUL content NUL, in this order.
const digest = createHash('sha256');
for (const name of ['package.json', 'package-lock.json', 'main.js', 'style.css', 'build.mjs']) {
  digest.update(Buffer.concat([Buffer.from(name), Buffer.from([0]), fs.readFileSync(path.join(webDir, name)),
    Buffer.from([0])]));
}
const versions = Object.fromEntries([...packages].sort().map(([name, dir]) =>
  [name, JSON.parse(fs.readFileSync(path.join(dir, 'package.json'), 'utf8')).version]));
fs.writeFileSync(path.join(outDir, 'BUILD.json'),
  JSON.stringify({sources_sha256: digest.digest('hex'), esbuild: esbuild.version, packages: versions}, null, 1) + '\n');
console.log(`web assets: ${packages.size} packages bundled into ${path.relative(process.cwd(), outDir)}`);
