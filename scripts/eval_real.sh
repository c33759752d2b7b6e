#!/usr/bin/env bash
# The bundled model on real camera images: dvo_eval on the five sequences of Debian's
# visp-images-data package (docs/EVALUATION.md, "Real cameras (ViSP)"), the trained model in
# fp32 and int8, each with and without --pose-refine, the fp32 model with the paper's pose head
# (--paper-pose), the untrained (random-weight) model, the baselines and the classical reference,
# all on the same frames. Writes out/eval_real/report.md
# (the tables), out/eval_real/summary.json (their numbers), each run's JSON and markdown
# (out/eval_real/json/SEQUENCE.VARIANT.{json,md}) and the alignment check images
# (out/eval_real/plots/); prints the report.
#
#   bash scripts/eval_real.sh                  # installs visp-images-data if missing, builds dvo_eval if needed
#   bash scripts/eval_real.sh --update-docs    # also puts the tables into docs/EVALUATION.md (between the
#                                              # "eval-real" markers)
#   bash scripts/eval_real.sh --report-only    # the report again from the JSON already in the output folder
#
# Environment: DVO_BUILD_DIR (default build/), DVO_SKIP_BUILD=1 (use the build as it is),
# DVO_EVAL_REAL_OUT (default out/eval_real), DVO_VISP_IMAGES (the ViSP-images folder; when set,
# nothing is installed; default /usr/share/visp-images-data/ViSP-images), DVO_EVAL_REAL_MAX_FRAMES
# (only the first N frames of each sequence: the tests' quick run; not with --update-docs).
#
# Time: 869 frames x 5 runs; about 2.5 minutes on the 2-core development machine with the build
# up to date (measured 2026-12-22 with the machine shared by other builds: 130 s at a load average
# of 5.6, 153 s at 7).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
build=${DVO_BUILD_DIR:-$root/build}
out=${DVO_EVAL_REAL_OUT:-$root/out/eval_real}
visp=${DVO_VISP_IMAGES:-/usr/share/visp-images-data/ViSP-images}
max_frames=${DVO_EVAL_REAL_MAX_FRAMES:-}
report_only=0
update_docs=0
for a in "$@"; do
  case "$a" in
    --report-only) report_only=1 ;;
    --update-docs) update_docs=1 ;;
    -h | --help) awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0"; exit 0 ;;
    *) echo "eval_real: unknown argument '$a' (--update-docs, --report-only, --help)" >&2; exit 2 ;;
  esac
done

if [ "$update_docs" -eq 1 ] && [ -n "$max_frames" ]; then
  echo "eval_real: --update-docs writes the tables of whole sequences: unset DVO_EVAL_REAL_MAX_FRAMES" >&2
  exit 2
fi
sequences=(mbt-cube mire-2 cube castel castle-simu)
trained=models/zoo/crocodvo-small-trained.dvo
int8=models/zoo/crocodvo-small-trained-int8.dvo
untrained=models/zoo/crocodvo-small-dpt-ad.dvo

install_package() {
  dpkg-query -W -f='${Status}' visp-images-data 2>/dev/null | grep -q "install ok installed" && return
  echo "eval_real: installing visp-images-data (about 75 MB)"
  local sudo=""
  [ "$(id -u)" -eq 0 ] || sudo="sudo"
  export DEBIAN_FRONTEND=noninteractive
  $sudo apt-get update -qq
  $sudo apt-get install -y -qq --no-install-recommends visp-images-data
}

# One dvo_eval run: run SEQUENCE VARIANT MODEL [dvo_eval options].
run() {
  local seq=$1 variant=$2 model=$3
  shift 3
  local args=(--model "$model" --dataset visp --sequence "$seq" --input "$visp" --threads 2 --quiet
              --json "$out/json/$seq.$variant.json")
  [ -n "$max_frames" ] && args+=(--max-frames "$max_frames")
  "$eval_bin" "${args[@]}" "$@" > "$out/json/$seq.$variant.md"
}

if [ "$report_only" -eq 0 ]; then
  [ -n "${DVO_VISP_IMAGES:-}" ] || install_package
  [ -d "$visp" ] || { echo "eval_real: no $visp" >&2; exit 1; }
  if [ -z "${DVO_SKIP_BUILD:-}" ]; then
    if [ -f "$build/build.ninja" ]; then
      cmake --build "$build" --target dvo_eval
    else
      DVO_BUILD_DIR="$build" bash scripts/build.sh
    fi
  fi
  eval_bin="$build/tools/dvo_eval"
  [ -x "$eval_bin" ] || { echo "eval_real: $eval_bin is not built" >&2; exit 1; }
  rm -rf "$out/json" "$out/plots"
  mkdir -p "$out/json" "$out/plots"
  start=$(date +%s)
  for seq in "${sequences[@]}"; do
    echo "eval_real: $seq" >&2
    extra=()
    case "$seq" in castel | castle-simu) extra=(--plots "$out/plots" --plot-prefix "$seq." --plot-frames 2) ;; esac
    [ "$seq" = castle-simu ] && extra+=(--self-check-oracle)  # ground-truth depth and poses agree?
    run "$seq" fp32 "$trained" --baselines --classical "${extra[@]}"
    run "$seq" fp32-refine "$trained" --pose-refine
    run "$seq" fp32-paper "$trained" --paper-pose
    if [ -f "$int8" ]; then
      run "$seq" int8 "$int8"
      run "$seq" int8-refine "$int8" --pose-refine
    fi
    run "$seq" untrained "$untrained"
  done
  seconds=$(($(date +%s) - start))
  cpu=$(sed -n 's/^model name[[:space:]]*: //p' /proc/cpuinfo | head -1)
  commit=$(git rev-parse --short HEAD 2>/dev/null || echo unknown)
  git diff --quiet HEAD -- runtime kernels tools 2>/dev/null || commit="$commit + uncommitted changes"
  /usr/bin/python3 - "$out/meta.json" "$seconds" "$cpu" "$(nproc)" "$(cut -d' ' -f1-3 /proc/loadavg)" \
    "$commit" "${max_frames:-all}" <<'EOF'
import datetime, json, sys
path, seconds, cpu, cores, load, commit, frames = sys.argv[1:]
json.dump({"date": datetime.date.today().isoformat(), "seconds": int(seconds), "cpu": cpu, "cores": int(cores),
           "load": load, "commit": commit, "max_frames": frames}, open(path, "w"), indent=1)
EOF
fi

[ -f "$out/meta.json" ] || { echo "eval_real: no $out/meta.json: run without --report-only first" >&2; exit 1; }

# The report: every table from the runs' JSON.
/usr/bin/python3 - "$out" <<'EOF'
import glob, json, math, os, sys, textwrap

out = sys.argv[1]
meta = json.load(open(os.path.join(out, "meta.json")))
runs = {}
for p in sorted(glob.glob(os.path.join(out, "json", "*.json"))):
    seq, variant = os.path.basename(p)[:-len(".json")].split(".", 1)
    runs[seq, variant] = json.load(open(p))
SEQUENCES = ["mbt-cube", "mire-2", "cube", "castel", "castle-simu"]
VARIANTS = [("fp32-paper", "trained, fp32, the paper's pose head (`--paper-pose`)"), ("fp32", "trained, fp32"), ("fp32-refine", "trained, fp32, `--pose-refine`"), ("int8", "trained, int8"),
            ("int8-refine", "trained, int8, `--pose-refine`"), ("untrained", "untrained (random weights)")]
VARIANTS = [v for v in VARIANTS if any(k[1] == v[0] for k in runs)]


def num(v, digits=4):
    return "n/a" if v is None or not math.isfinite(v) else f"{v:.{digits}f}"


def table(header, rows):
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


summary = {"meta": meta, "depth": {}, "still": {}, "moving": {}, "odometry": {}, "ms_per_frame": {}}
md = []
frames = "every frame" if meta["max_frames"] == "all" else f"the first {meta['max_frames']} frames of each sequence"
md.append(f"Generated by `bash scripts/eval_real.sh` on {meta['date']} ({meta['cpu']}, {meta['cores']} cores, load "
          f"average {meta['load']} at the end; runtime at {meta['commit']}; {frames}; {meta['seconds']} s).\n")

# The sequences
rows = []
for seq in SEQUENCES:
    r = runs.get((seq, "fp32"))
    if not r:
        continue
    k = r["intrinsics"]
    segs = ", ".join(f"{s['name']}" for s in r["segments"])
    rows.append([f"`{seq}`", r["sequence_note"].split(": ", 1)[-1], str(r["frames"]),
                 f"{k['fx']:.1f} {k['fy']:.1f} {k['cx']:.1f} {k['cy']:.1f} at {k['width']}x{k['height']}", segs])
md.append(table(["sequence", "what", "frames", "fx fy cx cy", "segments"], rows))

# Depth
rows = []
for seq in SEQUENCES:
    base = runs.get((seq, "fp32"))
    if not base or not base["depth"]["images"]:
        continue
    entries = [(label, runs[seq, v]["depth"], runs[seq, v]["depth"].get("spearman"))
               for v, label in VARIANTS if (seq, v) in runs and not v.endswith(("refine", "paper"))]
    b = base["baselines"]["depth"]
    entries += [("constant, median-scaled", b["median_constant"], None),
                ("constant, AbsRel-optimal per image (oracle)", b["best_constant"], None),
                ("row prior, 1/d = 1 + (y + 0.5)/h, median-scaled", b["row_prior"], b["row_prior"]["spearman"])]
    summary["depth"][seq] = {}
    for label, d, rho in entries:
        rows.append([f"`{seq}` ({d['images'] if 'images' in d else base['depth']['images']} images)", label,
                     num(d["abs_rel"]), num(d["sq_rel"]), num(d["rmse"]), num(d["a1"]), num(rho, 3)])
        summary["depth"][seq][label] = {"abs_rel": d["abs_rel"], "rmse": d["rmse"], "a1": d["a1"], "spearman": rho}
    summary["depth"][seq]["edge_px_mean"] = base["depth"].get("edge_px_mean")
if rows:
    md.append("**Depth** against the sensor's (castel: a real SR300, aligned to the image camera) or the renderer's "
              "(castle-simu) depth; per image median scaling except the oracle constant, 0.001 < gt < 10 m; "
              "Spearman: the rank correlation with the ground truth (n/a for a constant). The aligned depth's edges "
              "lie a median " + ", ".join(f"{num(summary['depth'][s]['edge_px_mean'], 2)} px ({s})"
                                          for s in summary["depth"]) +
              " from the image's edges (`align_*.png` in the plots folder).\n")
    md.append(table(["sequence", "depth", "AbsRel", "SqRel", "RMSE (m)", "d<1.25", "Spearman"], rows))


def methods(seq, seg_index):
    """(label, motion stats) of every method on one segment."""
    out = []
    for v, label in VARIANTS:
        if (seq, v) in runs and seg_index < len(runs[seq, v]["segments"]):
            out.append((label, runs[seq, v]["segments"][seg_index]["model"]))
    s = runs[seq, "fp32"]["segments"][seg_index]
    for key, label in (("classical", "classical, essential matrix"), ("classical_rotation", "classical, rotation only"),
                       ("zero_motion", "zero motion"), ("constant_velocity", "constant velocity (ground truth's previous step)"),
                       ("ground_truth", "ground truth")):
        if key in s:
            out.append((label, s[key]))
    return s, out


# Still segments: the drift
rows = []
for seq in SEQUENCES:
    if (seq, "fp32") not in runs:
        continue
    for i, seg in enumerate(runs[seq, "fp32"]["segments"]):
        if not seg["still"]:
            continue
        s, ms = methods(seq, i)
        key = f"{seq}: {seg['name']}"
        summary["still"][key] = {}
        for label, m in ms:
            rows.append([f"`{seq}`, {seg['name']}, {m['steps']} steps", label, num(m["rot_mean_deg"]),
                         num(m["rot_median_deg"]), num(m["acc_rot_deg"], 2), num(m["trans_rel_mean"], 5),
                         num(m["acc_trans_rel"], 4)])
            summary["still"][key][label] = {k: m[k] for k in ("rot_mean_deg", "rot_median_deg", "acc_rot_deg",
                                                               "trans_rel_mean", "acc_trans_rel")}
if rows:
    md.append("**Still camera: drift.** Every step should be the identity. Rotation per step and accumulated over the "
              "segment (the chained steps' angle); translation in units of the frame's median predicted depth, per "
              "step and accumulated (n/a for the classical methods: an essential matrix has no scale).\n")
    md.append(table(["segment", "method", "rot/step mean (deg)", "rot/step median (deg)", "accumulated rot (deg)",
                     "trans/step mean (x depth)", "accumulated trans (x depth)"], rows))

# Moving segments: the rotation rate
rows = []
for seq in SEQUENCES:
    if (seq, "fp32") not in runs:
        continue
    for i, seg in enumerate(runs[seq, "fp32"]["segments"]):
        if seg["still"]:
            continue
        s, ms = methods(seq, i)
        key = f"{seq}: {seg['name']}"
        summary["moving"][key] = {"flow_median_px": s.get("classical_flow_median_px")}
        for label, m in ms:
            if (label.startswith("zero") or label.startswith("constant")) and "ground_truth" not in s:
                continue  # their rate is 0 or undefined; against ground truth their error is a baseline
            rows.append([f"`{seq}`, {seg['name']}, {m['steps']} steps, median flow "
                         f"{num(s.get('classical_flow_median_px'), 2)} px", label, num(m["rot_mean_deg"]),
                         num(m["rot_median_deg"]), num(m["rot_err_mean_deg"])])
            summary["moving"][key][label] = {k: m[k] for k in ("rot_mean_deg", "rot_median_deg", "rot_err_mean_deg")}
if rows:
    md.append("**Moving camera: rotation rate** (mean and median rotation per step over the segment) and, with "
              "ground truth, the mean rotation error per step (the angle of G^-1 T).\n")
    md.append(table(["segment", "method", "rot/step mean (deg)", "rot/step median (deg)", "rot error/step (deg)"], rows))

# Odometry against ground truth
rows = []
for seq in SEQUENCES:
    base = runs.get((seq, "fp32"))
    if not base or not base.get("odometry"):
        continue
    entries = [(label, runs[seq, v]["odometry"]) for v, label in VARIANTS if (seq, v) in runs]
    b = base["baselines"]["odometry"]
    entries += [("zero motion", b["zero_motion"]), ("constant velocity (ground truth's previous step)",
                                                    b["constant_velocity"])]
    summary["odometry"][seq] = {}
    for label, o in entries:
        rows.append([f"`{seq}` ({o['poses']} poses)", label, num(o["ate_rmse"]), num(o["ate_se3_rmse"]),
                     num(o["rpe_trans_rmse"]), num(o["rpe_rot_rmse_deg"]), num(o["scale"], 3)])
        summary["odometry"][seq][label] = {k: o[k] for k in ("ate_rmse", "ate_se3_rmse", "rpe_trans_rmse",
                                                             "rpe_rot_rmse_deg", "scale")}
oracle = runs.get(("castle-simu", "fp32"), {}).get("self_check_oracle")
if oracle and oracle["per_frame"]:
    pf = oracle["per_frame"]
    mean = lambda k: sum(f[k] for f in pf) / len(pf)
    summary["castle_simu_oracle"] = {k: mean(k) for k in ("consistent_fraction", "photometric", "ddiff")}
    md.append(f"The ground truth checks itself: on castle-simu the self-check on the aligned depth and the inverted cMo "
              f"poses (`--self-check-oracle`, {len(pf)} pairs) finds {100 * mean('consistent_fraction'):.1f} % of the "
              f"valid pixels consistent, a mean photometric error of {mean('photometric'):.4f} (grey levels in [0, 1]) "
              f"and a mean D_diff of {mean('ddiff'):.4f}.\n")
if rows:
    md.append("**Odometry against ground truth** (rendered): ATE after the Sim(3) and the SE(3) Umeyama fit, RPE "
              "(translation scaled by the Sim(3) scale), metres and degrees.\n")
    md.append(table(["sequence", "method", "ATE Sim(3) (m)", "ATE SE(3) (m)", "RPE trans RMSE (m)",
                     "RPE rot RMSE (deg)", "Sim(3) scale"], rows))

# Speed
rows = []
for v, label in VARIANTS:
    ms = [runs[s, v]["model_info"]["mean_ms"] for s in SEQUENCES if (s, v) in runs]
    n = [runs[s, v]["frames"] for s in SEQUENCES if (s, v) in runs]
    mean = sum(a * b for a, b in zip(ms, n)) / sum(n)
    summary["ms_per_frame"][label] = mean
    rows.append([label, str(sum(n)), f"{mean:.1f}"])
md.append("**Time per frame** (`push_frame`, 160x128, 2 threads, the mean over the frames of every sequence; the "
          "machine is shared, so only a rough figure).\n")
md.append(table(["model", "frames", "ms/frame"], rows))

# Prose wrapped at 100 columns (docs/ style); tables as they are.
text = "\n".join(m if m.startswith("|") else textwrap.fill(m.strip(), 100, break_on_hyphens=False) + "\n"
                 for m in md)
open(os.path.join(out, "report.md"), "w").write("# Real cameras (ViSP): the bundled model\n\n" + text)
open(os.path.join(out, "tables.md"), "w").write(text)
json.dump(summary, open(os.path.join(out, "summary.json"), "w"), indent=1)
EOF

cat "$out/report.md"
if [ "$update_docs" -eq 1 ]; then
  /usr/bin/python3 - docs/EVALUATION.md "$out/tables.md" <<'EOF'
import re, sys
doc, tables = sys.argv[1], open(sys.argv[2]).read()
text = open(doc).read()
begin, end = "<!-- eval-real:begin -->", "<!-- eval-real:end -->"
if begin not in text or end not in text:
    sys.exit(f"eval_real: {doc} has no {begin} ... {end} markers")
head, rest = text.split(begin, 1)
open(doc, "w").write(head + begin + "\n" + tables + rest[rest.index(end):])
EOF
  check="$out/plots/castel.align_000020.png"  # the alignment check the section shows, at half size
  if [ -f "$check" ]; then
    /usr/bin/python3 - "$check" docs/img/eval_real_castel_align.png <<'EOF'
import sys
import numpy as np
sys.path.insert(0, "models")
from crocodvo import pngio
img = pngio.read_png(sys.argv[1]).astype(np.float32)
h, w = img.shape[0] // 2 * 2, img.shape[1] // 2 * 2
half = img[:h, :w].reshape(h // 2, 2, w // 2, 2, -1).mean(axis=(1, 3))
pngio.write_png(sys.argv[2], np.round(half).astype(np.uint8), filter_type="adaptive")
EOF
  fi
  echo "eval_real: updated docs/EVALUATION.md"
fi
echo "eval_real: $out/report.md, $out/summary.json"
