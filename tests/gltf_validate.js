// Runs Khronos glTF-Validator on each file given and prints one JSON report summary per line.
// Used by tests/test_gltf.py; NODE_PATH points at the folder where the test setup installed
// the npm package gltf-validator.
const fs = require("fs");
const validator = require("gltf-validator");

async function main() {
  for (const file of process.argv.slice(2)) {
    const bytes = new Uint8Array(fs.readFileSync(file));
    const report = await validator.validateBytes(bytes, { uri: file, maxIssues: 0 });
    const messages = report.issues.messages
      .filter((m) => m.severity === 0)
      .map((m) => `${m.code} ${m.pointer || ""}: ${m.message}`);
    console.log(JSON.stringify({
      file,
      errors: report.issues.numErrors,
      warnings: report.issues.numWarnings,
      error_messages: messages,
      warning_codes: [...new Set(report.issues.messages.filter((m) => m.severity === 1).map((m) => m.code))],
      unused: report.issues.messages.filter((m) => m.code === "UNUSED_OBJECT").map((m) => m.pointer),
    }));
  }
}
main().catch((e) => { console.error(String(e)); process.exit(2); });
