// Validates glTF files with the Khronos glTF validator (npm package
// gltf-validator, installed by validate-gltf.sh into the folder named by
// GLTF_VALIDATOR_DIR). Prints one summary line per file and every issue;
// exits 1 when any file has an error (or cannot be read), 0 otherwise.
//
// Usage: GLTF_VALIDATOR_DIR=DIR node validate-gltf.mjs FILE.gltf...
import { readFile } from 'node:fs/promises';
import { createRequire } from 'node:module';
import path from 'node:path';

const dir = process.env.GLTF_VALIDATOR_DIR;
if (!dir) {
  console.error('validate-gltf: set GLTF_VALIDATOR_DIR to the folder gltf-validator is installed in');
  process.exit(2);
}
const require = createRequire(path.join(path.resolve(dir), 'validate-gltf.cjs'));
const validator = require('gltf-validator');
const SEVERITY = ['error', 'warning', 'info', 'hint'];

let failed = false;
for (const file of process.argv.slice(2)) {
  let report;
  try {
    const bytes = new Uint8Array(await readFile(file));
    report = await validator.validateBytes(bytes, {
      uri: path.basename(file),
      maxIssues: 0,
      // Everything is embedded; an external reference would be a fault of the export.
      externalResourceFunction: (uri) =>
        Promise.reject(new Error(`external resource ${uri} not allowed`)),
    });
  } catch (error) {
    console.error(`${file}: could not validate: ${error}`);
    failed = true;
    continue;
  }
  const { numErrors, numWarnings, numInfos, numHints, messages } = report.issues;
  const info = report.info ?? {};
  console.log(
    `${file}: ${numErrors} errors, ${numWarnings} warnings, ${numInfos} infos, ${numHints} hints` +
      ` (glTF ${info.version}: ${info.animationCount ?? 0} animation, ` +
      `${info.drawCallCount ?? 0} draw calls, ${info.totalVertexCount ?? 0} vertices, ` +
      `${info.totalTriangleCount ?? 0} triangles)`,
  );
  for (const m of messages) {
    console.log(`  ${SEVERITY[m.severity] ?? m.severity} ${m.code} at ${m.pointer ?? '(document)'}: ${m.message}`);
  }
  if (numErrors > 0) failed = true;
}
process.exit(failed ? 1 : 0);
