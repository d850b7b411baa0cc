// Loads glTF exports with three.js's own GLTFLoader (npm package three,
// installed by validate-gltf.sh into the folder named by GLTF_VALIDATOR_DIR),
// plays each one's animation with an AnimationMixer (LoopOnce, clamped at the
// end, as the README tells three.js users) and checks, at every sample time
// of the matching result document, that the node `body` is where the result
// says: its matrixWorld is the sample's pose [R | p] seen in glTF's y-up frame,
// C [R | p] C^T with C: (x, y, z) -> (x, z, -y). Exits 1 on any mismatch.
// A CUBICSPLINE export is played by three's own spline interpolants (per the
// spec, the rotation normalized), so the same check holds its curves, between
// its thinned keys too, to every sample.
//
// Usage: GLTF_VALIDATOR_DIR=DIR node three-check.mjs NAME.gltf...
// (each NAME.gltf beside its result document NAME.result.json)
import { readFile } from 'node:fs/promises';
import path from 'node:path';
import { pathToFileURL } from 'node:url';

const TOLERANCE = 1e-5;

const dir = process.env.GLTF_VALIDATOR_DIR;
if (!dir) {
  console.error('three-check: set GLTF_VALIDATOR_DIR to the folder three is installed in');
  process.exit(2);
}
// three's FileLoader (which reads the embedded data: URI buffer with fetch)
// reports progress with the browser's ProgressEvent, which Node lacks.
globalThis.ProgressEvent ??= class ProgressEvent extends Event {
  constructor(type, { lengthComputable = false, loaded = 0, total = 0 } = {}) {
    super(type);
    Object.assign(this, { lengthComputable, loaded, total });
  }
};

const modules = path.join(path.resolve(dir), 'node_modules', 'three');
const THREE = await import(pathToFileURL(path.join(modules, 'build', 'three.module.js')));
const { GLTFLoader } = await import(
  pathToFileURL(path.join(modules, 'examples', 'jsm', 'loaders', 'GLTFLoader.js'))
);

/// The sample's pose in glTF's frame, row-major 4x4: C [R | p] C^T.
function expectedMatrix(sample) {
  const { w, x, y, z } = sample.rotation;
  const r = [
    [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
    [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
    [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
  ];
  const c = [
    [1, 0, 0],
    [0, 0, 1],
    [0, -1, 0],
  ];
  const times = (a, b) => a.map((row) => b[0].map((_, j) => row.reduce((s, v, k) => s + v * b[k][j], 0)));
  const transpose = (a) => a[0].map((_, j) => a.map((row) => row[j]));
  const rotation = times(times(c, r), transpose(c));
  const p = sample.translation;
  const translation = c.map((row) => row[0] * p[0] + row[1] * p[1] + row[2] * p[2]);
  return [...rotation.map((row, i) => [...row, translation[i]]), [0, 0, 0, 1]];
}

function load(text) {
  return new Promise((resolve, reject) => new GLTFLoader().parse(text, '', resolve, reject));
}

let failed = false;
for (const file of process.argv.slice(2)) {
  const resultFile = file.replace(/\.gltf$/, '.result.json');
  try {
    const [gltfText, resultText] = await Promise.all([readFile(file, 'utf8'), readFile(resultFile, 'utf8')]);
    const { samples } = JSON.parse(resultText);
    const gltf = await load(gltfText);
    const scene = gltf.scene;
    const body = scene.getObjectByName('body');
    if (!body) throw new Error('no object named body');
    const offset = gltf.asset?.extras?.time_offset ?? 0;
    const mixer = new THREE.AnimationMixer(scene);
    const action = mixer.clipAction(gltf.animations[0]);
    action.setLoop(THREE.LoopOnce, 1);
    action.clampWhenFinished = true;
    action.play();
    let worst = 0;
    const mismatches = [];
    samples.forEach((sample, i) => {
      mixer.setTime(sample.time - offset);
      scene.updateMatrixWorld(true);
      const m = body.matrixWorld.elements; // column-major
      const expected = expectedMatrix(sample);
      const scale = Math.max(1, ...sample.translation.map(Math.abs));
      let error = 0;
      for (let row = 0; row < 4; row++) {
        for (let col = 0; col < 4; col++) {
          error = Math.max(error, Math.abs(m[4 * col + row] - expected[row][col]) / scale);
        }
      }
      worst = Math.max(worst, error);
      if (error > TOLERANCE) mismatches.push(`sample ${i} (time ${sample.time}): off by ${error.toExponential(2)}`);
    });
    const interpolation = JSON.parse(gltfText).animations[0].samplers[0].interpolation;
    console.log(
      `three-check: ${file}: ${interpolation}, ${samples.length} samples, clip ${gltf.animations[0].duration.toFixed(3)} s; ` +
        `largest difference ${worst.toExponential(2)} (tolerance ${TOLERANCE}); three r${THREE.REVISION}`,
    );
    for (const m of mismatches.slice(0, 5)) console.log(`  ${m}`);
    if (mismatches.length > 0) failed = true;
  } catch (error) {
    console.error(`three-check: ${file}: ${error?.stack ?? error}`);
    failed = true;
  }
}
process.exit(failed ? 1 : 0);
