// Validates glTF files with the Khronos glTF validator; prints one JSON report per file
// on one line each: {"path", "errors", "warnings", "infos", "messages"}.
import { validateBytes } from 'gltf-validator';
import { readFileSync } from 'fs';

for (const path of process.argv.slice(2)) {
  const report = await validateBytes(new Uint8Array(readFileSync(path)), { maxIssues: 100 });
  const issues = report.issues;
  console.log(JSON.stringify({
    path,
    errors: issues.numErrors,
    warnings: issues.numWarnings,
    infos: issues.numInfos,
    messages: issues.messages.map(m => `${m.code} ${m.pointer || ''}: ${m.message}`),
  }));
}
