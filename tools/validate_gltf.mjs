#!/usr/bin/env node
// Validates one .glb or .gltf file with the Khronos glTF-Validator (npm `gltf-validator`,
// pinned in package.json; install with `npm ci` at the repository root).
//
// Usage: node tools/validate_gltf.mjs PATH
//
// Prints the report's issue counts as one JSON object on stdout, for example
//   {"path":"a.glb","validatorVersion":"2.0.0-dev.3.10","numErrors":0,"numWarnings":0,
//    "numInfos":1,"numHints":0,"messages":[...]}
// where `messages` lists every error and warning (code, pointer, message).
// Exit status: 0 when the report has no errors, 1 when it has, 2 on usage or I/O errors.
// External resources are resolved relative to the file, so a .gltf with a separate .bin works
// too; the engine's exports are self-contained.

import { readFile } from 'node:fs/promises';
import path from 'node:path';
import * as validator from 'gltf-validator';

async function main() {
  const file = process.argv[2];
  if (!file || process.argv.length > 3) {
    console.error('usage: node tools/validate_gltf.mjs PATH');
    return 2;
  }
  let bytes;
  try {
    bytes = new Uint8Array(await readFile(file));
  } catch (err) {
    console.error(`${file}: ${err.message}`);
    return 2;
  }
  const dir = path.dirname(file);
  const report = await validator.validateBytes(bytes, {
    uri: path.basename(file),
    maxIssues: 0,
    externalResourceFunction: async (uri) =>
      new Uint8Array(await readFile(path.resolve(dir, decodeURIComponent(uri)))),
  });
  const issues = report.issues;
  const summary = {
    path: file,
    validatorVersion: report.validatorVersion,
    numErrors: issues.numErrors,
    numWarnings: issues.numWarnings,
    numInfos: issues.numInfos,
    numHints: issues.numHints,
    // Severity 0 = error, 1 = warning; infos and hints are only counted.
    messages: issues.messages
      .filter((m) => m.severity <= 1)
      .map((m) => ({ code: m.code, severity: m.severity, pointer: m.pointer, message: m.message })),
  };
  console.log(JSON.stringify(summary));
  return issues.numErrors > 0 ? 1 : 0;
}

main().then(
  (code) => {
    process.exitCode = code;
  },
  (err) => {
    console.error(`validation failed: ${err && err.message ? err.message : err}`);
    process.exitCode = 2;
  },
);
