#!/usr/bin/env node
// ONNX Runtime (onnxruntime-node, CPU) on a pair-form CroCo-DVO graph (export_onnx.py).
//
//   node run_ort.js --model M.onnx --res WxH [--threads 2] [--warmup 1]            serve mode
//   node run_ort.js --model M.onnx --res WxH --check IN.bin --out OUT.bin           one run
//   node run_ort.js --encoder E.onnx --decoder D.onnx --res WxH [...]               stream form
//   node run_ort.js ... --frames N [--no-spin]                                       N frames, exit
//
// Stream form (export_onnx.py export_stream): one timed iteration is one new frame: the encoder
// graph on it, then the decoder graph on its tokens and hooks and the previous frame's tokens,
// which the driver keeps (what a user of ONNX Runtime would build to encode once per frame). Check
// mode encodes prev, then cur, then decodes.
//
// Session: intra-op threads 2 (--threads), inter-op 1, sequential execution, all graph
// optimisations; --no-spin stops idle intra-op threads from spinning (for bench/arm/predict.py,
// which counts the instructions each thread runs: a spinning thread would count its waits).
// --frames N runs N iterations after the warm-up and exits, printing nothing. Serve mode
// (bench/peers/run_bench.py): after loading and warm-up prints one JSON line {"event": "ready",
// ...}, then answers "run N" on stdin with one line of N latencies (ms) and "quit" by exiting.
// Check mode: IN.bin holds cur then prev (float32 [1,3,H,W] each, raw little-endian); OUT.bin
// receives depth then pose6.
'use strict';

const fs = require('fs');
const path = require('path');
const readline = require('readline');

function loadOrt() {
  try {
    return require(path.join(__dirname, 'node_modules', 'onnxruntime-node'));
  } catch (e) {
    process.stderr.write('run_ort: onnxruntime-node is not installed in bench/peers/node_modules ' +
                         '(cd bench/peers && npm install --ignore-scripts --no-package-lock)\n');
    process.exit(3);
  }
}

function parseArgs(argv) {
  const a = {threads: 2, warmup: 1};
  for (let i = 2; i < argv.length; ++i) {
    const k = argv[i];
    const v = argv[i + 1];
    if (k === '--model') a.model = v, ++i;
    else if (k === '--encoder') a.encoder = v, ++i;
    else if (k === '--decoder') a.decoder = v, ++i;
    else if (k === '--res') a.res = v, ++i;
    else if (k === '--threads') a.threads = parseInt(v, 10), ++i;
    else if (k === '--warmup') a.warmup = parseInt(v, 10), ++i;
    else if (k === '--check') a.check = v, ++i;
    else if (k === '--out') a.out = v, ++i;
    else if (k === '--frames') a.frames = parseInt(v, 10), ++i;
    else if (k === '--no-spin') a.noSpin = true;
    else throw new Error('unknown option ' + k);
  }
  if (!(a.model || (a.encoder && a.decoder)) || !a.res) {
    throw new Error('--model (or --encoder and --decoder) and --res are required');
  }
  const m = /^(\d+)x(\d+)$/i.exec(a.res);
  if (!m) throw new Error('--res expects WxH');
  a.width = parseInt(m[1], 10);
  a.height = parseInt(m[2], 10);
  return a;
}

function residentMemory() {
  const out = {};
  try {
    for (const line of fs.readFileSync('/proc/self/status', 'utf8').split('\n')) {
      if (line.startsWith('VmRSS:')) out.vm_rss_kib = parseInt(line.slice(6), 10);
      if (line.startsWith('VmHWM:')) out.vm_hwm_kib = parseInt(line.slice(6), 10);
    }
  } catch (e) { /* no /proc */ }
  return out;
}

function emit(obj) { process.stdout.write(JSON.stringify(obj) + '\n'); }

async function main() {
  const a = parseArgs(process.argv);
  const ort = loadOrt();
  const options = {
    intraOpNumThreads: a.threads,
    interOpNumThreads: 1,
    executionMode: 'sequential',
    graphOptimizationLevel: 'all',
  };
  if (a.noSpin) options.extra = {session: {intra_op: {allow_spinning: '0'}}};
  const t0 = performance.now();
  const session = a.model ? await ort.InferenceSession.create(a.model, options) : null;
  const encoder = a.encoder ? await ort.InferenceSession.create(a.encoder, options) : null;
  const decoder = a.decoder ? await ort.InferenceSession.create(a.decoder, options) : null;
  const loadMs = performance.now() - t0;
  const n = 3 * a.width * a.height;
  const dims = [1, 3, a.height, a.width];

  // Stream form: encode one image, decode it against the previous frame's tokens.
  let prevTokens = null;
  async function encode(img) {
    return encoder.run({img: new ort.Tensor('float32', img, dims)});
  }
  async function decodeWith(enc, prev) {
    const feeds = {enc_cur: enc.tokens, enc_prev: prev};
    for (const name of decoder.inputNames) if (name.startsWith('hook')) feeds[name] = enc[name];
    return decoder.run(feeds);
  }
  async function pushFrame(img) {
    const enc = await encode(img);
    const out = await decodeWith(enc, prevTokens || enc.tokens);
    prevTokens = enc.tokens;
    return out;
  }

  if (a.check) {
    const buf = fs.readFileSync(a.check);
    const all = new Float32Array(buf.buffer, buf.byteOffset, buf.byteLength / 4);
    if (all.length !== 2 * n) throw new Error(`${a.check}: ${all.length} floats, expected ${2 * n}`);
    let out;
    if (session) {
      out = await session.run({cur: new ort.Tensor('float32', all.slice(0, n), dims),
                               prev: new ort.Tensor('float32', all.slice(n, 2 * n), dims)});
    } else {
      await pushFrame(all.slice(n, 2 * n));
      out = await pushFrame(all.slice(0, n));
    }
    const depth = out.depth.data, pose6 = out.pose6.data;
    const res = new Float32Array(depth.length + pose6.length);
    res.set(depth, 0);
    res.set(pose6, depth.length);
    fs.writeFileSync(a.out, Buffer.from(res.buffer));
    return;
  }

  // Timing inputs: any values do (no runtime's speed depends on them); fixed for repeatability.
  const cur = new Float32Array(n), prev = new Float32Array(n);
  let s = 12345;
  for (let i = 0; i < n; ++i) {
    s = (s * 1103515245 + 12345) >>> 0;
    cur[i] = ((s >>> 8) / 16777216) * 4 - 2;
    prev[i] = cur[i] * 0.9 + 0.05;
  }
  const feeds = {cur: new ort.Tensor('float32', cur, dims), prev: new ort.Tensor('float32', prev, dims)};
  // Stream form: frames alternate between the two images, as a moving camera's would differ.
  let frame = 0;
  const runOnce = session ? () => session.run(feeds) : () => pushFrame((frame++ % 2) ? prev : cur);
  if (!session) await pushFrame(prev);
  for (let i = 0; i < a.warmup; ++i) await runOnce();
  if (a.frames !== undefined) {
    for (let i = 0; i < a.frames; ++i) await runOnce();
    for (const x of [session, encoder, decoder]) if (x && x.release) await x.release();
    return;
  }
  emit({event: 'ready', runtime: 'onnxruntime-node', version: ort.env.versions ? ort.env.versions.node : '',
        model_load_ms: loadMs, threads: a.threads, options, memory: residentMemory()});

  const rl = readline.createInterface({input: process.stdin, terminal: false});
  for await (const raw of rl) {
    const line = raw.trim();
    if (line === 'quit') break;
    const m = /^run (\d+)$/.exec(line);
    if (!m) {
      emit({event: 'error', message: 'unknown command: ' + line});
      continue;
    }
    const lat = [];
    for (let i = 0; i < parseInt(m[1], 10); ++i) {
      const t = performance.now();
      await runOnce();
      lat.push(performance.now() - t);
    }
    emit({event: 'samples', samples: {latency_ms: lat}, memory: residentMemory()});
  }
  rl.close();
  for (const x of [session, encoder, decoder]) if (x && x.release) await x.release();
}

main().catch((e) => {
  process.stderr.write('run_ort: ' + (e && e.stack ? e.stack : e) + '\n');
  process.exit(1);
});
