// Validate one .glb/.gltf with the Khronos glTF-Validator; print its JSON report on stdout.
// Usage: NODE_PATH=<cache>/node_modules node validate.cjs FILE
// Exit code 0 when the report has no errors, 1 when it has some, 2 when the file cannot be read or parsed.
const fs = require("fs");
const path = require("path");
const validator = require("gltf-validator");

const file = process.argv[2];
if (!file) {
  console.error("usage: node validate.cjs FILE");
  process.exit(2);
}
let bytes;
try {
  bytes = new Uint8Array(fs.readFileSync(file));
} catch (err) {
  console.error(`${file}: ${err.message}`);
  process.exit(2);
}
validator
  .validateBytes(bytes, { uri: path.basename(file), maxIssues: 0, writeTimestamp: false })
  .then((report) => {
    process.stdout.write(JSON.stringify(report, null, 2) + "\n");
    process.exit(report.issues.numErrors > 0 ? 1 : 0);
  })
  .catch((err) => {
    console.error(`${file}: the validator failed: ${err}`);
    process.exit(2);
  });
