// Runs an ONNX policy in onnxruntime (onnxruntime-node) on the rows of an observation CSV, as the lab's own stack
// would: node onnx_actions.js MODEL.onnx OBSERVATIONS.csv. The CSV's header names the model's observation fields
// (in the model's order); prints a_fx,a_fy,a_m per row, as `zerog act` does.
'use strict';
const fs = require('fs');
const ort = require('onnxruntime-node');

async function main() {
  const [model, csv] = process.argv.slice(2);
  if (!model || !csv) throw new Error('usage: node onnx_actions.js MODEL.onnx OBSERVATIONS.csv');
  const lines = fs.readFileSync(csv, 'utf8').split('\n').filter((l) => l.trim() !== '');
  const width = lines[0].split(',').length;
  const rows = lines.slice(1).map((l) => l.split(',').map(Number));
  const data = new Float32Array(rows.length * width);
  rows.forEach((r, i) => {
    if (r.length !== width || r.some((v) => !Number.isFinite(v))) throw new Error(`${csv}: row ${i + 2} is not ${width} numbers`);
    data.set(r, i * width);
  });
  const session = await ort.InferenceSession.create(model);
  if (session.inputNames[0] !== 'obs' || session.outputNames[0] !== 'action')
    throw new Error(`expected input obs and output action, got ${session.inputNames} -> ${session.outputNames}`);
  const out = await session.run({ obs: new ort.Tensor('float32', data, [rows.length, width]) });
  const action = out.action;
  if (action.dims.length !== 2 || action.dims[0] !== rows.length || action.dims[1] !== 3)
    throw new Error(`action has shape [${action.dims}], expected [${rows.length}, 3]`);
  const text = ['a_fx,a_fy,a_m'];
  for (let i = 0; i < rows.length; ++i)
    text.push(Array.from(action.data.slice(3 * i, 3 * i + 3), (v) => v.toPrecision(9)).join(','));
  process.stdout.write(text.join('\n') + '\n');
}

main().catch((e) => {
  process.stderr.write(`onnx_actions.js: ${e.message}\n`);
  process.exit(1);
});
