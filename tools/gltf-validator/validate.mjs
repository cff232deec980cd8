// Validates glTF/GLB files with the official Khronos validator.
// Usage: node validate.mjs FILE... ; prints one JSON line per file
// ({file, errors, warnings, infos, messages}) and exits 1 if any file has errors.
import { readFile } from 'node:fs/promises';
import path from 'node:path';
import validator from 'gltf-validator';

let failed = false;
for (const file of process.argv.slice(2)) {
  const data = new Uint8Array(await readFile(file));
  const report = await validator.validateBytes(data, {
    uri: path.basename(file),
    maxIssues: 100,
    externalResourceFunction: (uri) =>
      readFile(path.join(path.dirname(file), decodeURIComponent(uri))).then((b) => new Uint8Array(b)),
  });
  const i = report.issues;
  const messages = i.messages
    .filter((m) => m.severity <= 2)
    .map((m) => `${['error', 'warning', 'info'][m.severity]} ${m.code} ${m.pointer ?? ''}: ${m.message}`);
  console.log(JSON.stringify({ file, errors: i.numErrors, warnings: i.numWarnings, infos: i.numInfos, messages }));
  if (i.numErrors > 0) failed = true;
}
process.exit(failed ? 1 : 0);
